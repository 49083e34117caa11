"""The fault matrix's plan and its physics (lbdrake/evaluation/fault_matrix.py), without running
it: start times from the feasibility analysis, which faults each policy can take, and what a
withheld channel leaves avoidable."""

from lbdrake.analysis.feasibility import expect_case
from lbdrake.evaluation import fault_matrix as fm
from lbdrake.paths import DIAGRAMS_DIR
from lbdrake.scenario import load_scenario


def test_start_times_come_from_when_the_first_observation_can_reach_the_rover():
    s = load_scenario(DIAGRAMS_DIR / fm.BLIND_CORNER, fm.CONDITION, ["policy: connected"])
    known = min(c.known_s for c in expect_case(s).agents[0].channels)
    starts = fm.start_times()
    assert starts == {"before": 0.0, "at": round(known, 3), "after": round(known + fm.AFTER_S, 3)}
    assert 0.0 < starts["at"] < 0.5  # the pole camera's pipeline: frame, tracker, V2I, control


def test_the_plan_runs_every_fault_each_policy_has_a_producer_for():
    trials = fm.matrix_trials()
    corner = [t for t in trials if t.header["site"] == "blind_corner"]
    per_policy = {p: [t for t in corner if t.header["policy"] == p] for p in fm.POLICIES}
    n_all = len([f for f in fm.BLIND_CORNER_FAULTS if f.target not in fm.CONNECTED_ONLY])
    for p, rows in per_policy.items():
        n = len(fm.BLIND_CORNER_FAULTS) if p.startswith("connected") else n_all
        assert len(rows) == 1 + 3 * n  # the fault-free run and three starts per fault
    assert len({t.key for t in trials}) == len(trials)
    garage = [t for t in trials if t.header["site"] == "garage"]
    long = f"lidar blackout {fm.GARAGE_LONG_BLACKOUT[1]:g} s"
    assert {t.header["fault"] for t in garage} == (
        {"no fault", long, long + ", consumer IMU"} | {f.label for f in fm.GARAGE_FAULTS}
    )
    # Every fault lasts LENGTH_S from its start.
    t = next(t for t in corner if t.key == "blind_corner/connected/v2i_outage_at")
    assert f"start_s: {fm.start_times()['at']}" in t.overrides[-1]
    assert f"end_s: {round(fm.start_times()['at'] + fm.LENGTH_S, 3)}" in t.overrides[-1]


def _expect(policy, fault, when):
    t0 = fm.start_times()[when]
    f = next(f for f in fm.BLIND_CORNER_FAULTS if f.label == fault)
    return fm.expect_under_fault(
        str(DIAGRAMS_DIR / fm.BLIND_CORNER),
        fm.CONDITION,
        (f"policy: {policy}", "simulation.end_when_junction_cleared: true", f.yaml(t0, fm.LENGTH_S)),
    )


def test_withholding_the_pole_camera_leaves_connected_only_its_late_onboard_view():
    # Condition 3: the VLP-16 sees the RC car at 1.25 s, too late to stop (seed 003): with the
    # pole camera's data withheld from the start the collision is unavoidable for connected...
    assert not _expect("connected", "V2I outage", "before").avoidable
    # ...but connected_cautious, which takes missing V2I data for a hidden agent, could still
    # stop short had it braked one message period after the outage began.
    cautious = _expect("connected_cautious", "V2I outage", "before")
    assert cautious.avoidable and cautious.why.startswith("stop at the fault")
    # Once the first observation has reached the rover the fault takes nothing it needs.
    assert _expect("connected", "V2I outage", "after").avoidable


def test_localization_faults_withhold_no_perception_channel():
    for fault in ("IMU bias step", "IMU blackout", "scan matcher blackout"):
        assert _expect("connected", fault, "before").avoidable
        assert not _expect("onboard", fault, "before").avoidable  # seed 003's onboard failure
