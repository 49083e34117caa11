"""Seed 003 reproduction machinery: trial plans, resume, classification, the detection recorder,
low-light exposure and the Meshcat extras of the connected policies."""

import json
import math

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.math import RigidTransform

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.control.collision_aware_controller import ControllerStatus, ThreatMarker
from lbdrake.control.policy import Caution, Policy
from lbdrake.evaluation import seed003, trials
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.perception.camera_detector import ReadNoise, expose
from lbdrake.scenario import load_scenario
from lbdrake.sim.detection_recorder import DetectionRecorder

# Seed 003 table 1: the RC car's global baseline velocity, 2.975 m/s (SD 0.681 m/s), and the
# ten trials' average speeds.
PAPER_RC_MEAN, PAPER_RC_SD = 2.975, 0.681
PAPER_TABLE1_TRIAL_MEANS = (3.045, 2.292, 2.978, 2.922, 3.012, 2.988, 2.972, 3.018, 2.961, 2.937)
POLICIES = ("onboard", "onboard_cautious", "connected", "connected_cautious")
# The oracle reference: cheap builds that keep every policy's wiring.
ORACLE = ("perception_source: oracle", "localization: ground_truth")


def test_table2_plan_is_ten_seeded_trials_per_condition_and_policy():
    specs = seed003.table2_specs(10)
    assert len(specs) == 3 * 2 * 10
    assert len({s.key for s in specs}) == len(specs)
    speeds = [
        s.meta["rc_speed_mps"] for s in specs if s.meta["condition"] == "condition_3" and s.meta["policy"] == "onboard"
    ]
    # The same draw for both policies (common random numbers) and on every call.
    assert speeds == [
        s.meta["rc_speed_mps"]
        for s in specs
        if s.meta["condition"] == "condition_3" and s.meta["policy"] == "connected"
    ]
    assert speeds == [
        s.meta["rc_speed_mps"]
        for s in seed003.table2_specs(10)
        if s.meta["condition"] == "condition_3" and s.meta["policy"] == "onboard"
    ]
    lo, hi = seed003.RC_SPEED_RANGE
    assert all(lo <= v <= hi for v in speeds)
    # Every trial's overrides load: bad plans fail here, not an hour into a run.
    for s in specs[::10]:
        sc = load_scenario(s.file, s.scenario, s.overrides)
        assert sc.perception_source == "sensors" and sc.localization == "ekf"
        assert sc.agents[0].speed_mps == pytest.approx(s.meta["rc_speed_mps"], abs=1e-4)
    # --rc-speeds table1: trial k runs at table 1's trial-k mean.
    t1 = [
        s
        for s in seed003.table2_specs(10, "table1")
        if s.meta["condition"] == "condition_1" and s.meta["policy"] == "onboard"
    ]
    assert tuple(s.meta["rc_speed_mps"] for s in t1) == PAPER_TABLE1_TRIAL_MEANS


def _clipped_normal_moments(mu, sd, lo, hi):
    """Mean and SD of clip(X, lo, hi) for X ~ N(mu, sd), and the probability of each bound."""
    Phi = lambda z: 0.5 * (1 + math.erf(z / math.sqrt(2)))  # noqa: E731
    phi = lambda z: math.exp(-z * z / 2) / math.sqrt(2 * math.pi)  # noqa: E731
    a, b = (lo - mu) / sd, (hi - mu) / sd
    p_lo, p_hi, inside = Phi(a), 1 - Phi(b), Phi(b) - Phi(a)
    m1 = lo * p_lo + hi * p_hi + mu * inside + sd * (phi(a) - phi(b))
    m2 = (
        lo**2 * p_lo
        + hi**2 * p_hi
        + (mu**2 + sd**2) * inside
        + 2 * mu * sd * (phi(a) - phi(b))
        + sd**2 * (a * phi(a) - b * phi(b))
    )
    return m1, math.sqrt(m2 - m1**2), p_lo, p_hi


def test_rc_speeds_follow_the_paper_distribution():
    # The plan's speeds are table 1's baseline, N(2.975, 0.681), clipped to the car's range.
    assert (seed003.RC_SPEED_MEAN, seed003.RC_SPEED_SD) == (PAPER_RC_MEAN, PAPER_RC_SD)
    assert seed003.TABLE1_TRIAL_MEANS == PAPER_TABLE1_TRIAL_MEANS
    n = 4000
    v = np.array(seed003.rc_speeds(n, seed=1))
    lo, hi = seed003.RC_SPEED_RANGE
    mean, sd, p_lo, p_hi = _clipped_normal_moments(PAPER_RC_MEAN, PAPER_RC_SD, lo, hi)
    # Within four standard errors of the clipped normal's moments (SE of the SD ~ sd / sqrt(2n)).
    assert abs(v.mean() - mean) < 4 * sd / math.sqrt(n)
    assert abs(v.std() - sd) < 4 * sd / math.sqrt(2 * n)
    for bound, p in ((lo, p_lo), (hi, p_hi)):
        assert abs(np.mean(v == bound) - p) < 4 * math.sqrt(p * (1 - p) / n)
    assert lo <= v.min() and v.max() <= hi


def test_table8_and_matrix_plans_cover_every_case_and_cell():
    t8 = seed003.table8_specs(2)
    assert sorted({s.meta["case"] for s in t8}) == list(range(1, 11))
    for s in t8[::2]:
        sc = load_scenario(s.file, s.scenario, s.overrides)
        assert sc.policy == "connected" and 2.0 <= sc.ego.cruise_speed_mps <= 2.5
    m = seed003.matrix_specs(1)
    cells = {(s.meta["policy"], s.meta["latency_s"], s.meta["loss"]) for s in m}
    assert len(cells) == 2 + 2 * 16
    sc = load_scenario(m[-1].file, m[-1].scenario, m[-1].overrides)
    assert sc.v2i.latency_s == 0.5 and sc.v2i.loss == 0.5 and sc.simulation.end_when_junction_cleared
    # Only the matrix's trials measure stopping feasibility; each is stored under its part.
    assert all(s.trial().measure is seed003.stopping_feasible for s in m)
    assert all(s.trial().measure is None and s.trial().key == f"table8/{s.key}" for s in t8)


def test_run_specs_resumes_and_records_errors(tmp_path, monkeypatch):
    specs = seed003.table8_specs(2)[:4]
    calls, failing = [], [True]

    def fake(trial):
        calls.append(trial.header["key"])
        if trial.header["key"].endswith("02") and failing[0]:
            return dict(trial.header, status="error", error="RuntimeError: boom")
        return dict(trial.header, status="ok", collision=False)

    monkeypatch.setattr(trials, "run_trial", fake)
    first = seed003.run_specs(specs, tmp_path, jobs=1, progress=lambda m: None)
    assert len(first) == 4 and sum(r["status"] == "error" for r in first) == 2
    assert json.loads((tmp_path / "table8" / f"{specs[1].key}.json").read_text())["error"] == "RuntimeError: boom"
    calls.clear()
    failing[0] = False
    again = seed003.run_specs(specs, tmp_path, jobs=1, progress=lambda m: None)
    # Finished trials are not repeated; the ones that raised are.
    assert sorted(calls) == sorted(s.key for s in specs if s.key.endswith("02"))
    assert all(r["status"] == "ok" for r in again)
    assert not list(tmp_path.rglob("*.tmp"))


def test_outcome_classification():
    base = dict(
        status="ok",
        collision=False,
        threat="rc_car",
        min_gap_m=2.0,
        stopped=True,
        brake_cause="rc_car",
        brake_onset_s=1.0,
        slow_onset_s=None,
    )
    assert seed003.outcome_label(base) == "stopped for RC car"
    assert seed003.outcome_label({**base, "min_gap_m": 0.2}) == "near miss"
    assert seed003.outcome_label({**base, "collision": True, "collision_speed_mps": 3.2}).startswith("collision")
    assert seed003.table8_status(base) == "S"
    assert seed003.table8_status({**base, "brake_cause": "far_wall", "slow_onset_s": 0.3}) == "Y"
    assert seed003.table8_status({**base, "brake_cause": "inside_corner_wall", "slow_onset_s": None}) == "F"
    assert seed003.table8_status({"status": "error"}) == "E"


def _obstacle(p, source="lidar", stamp=0.0):
    return Obstacle(id=1, name="", source=source, stamp=stamp, p_W=p, yaw=0.0, half_extents=(0.2, 0.1))


def test_detection_recorder_credits_the_first_report_near_the_agent_only():
    rec = DetectionRecorder(["lidar", "v2i"], [(1, 0.25)], ego_body=0, rate_hz=20.0)
    ctx = rec.CreateDefaultContext()
    poses = [RigidTransform([0.0, 0.0, 0.0]), RigidTransform([1.75, 2.0, 0.0])]
    rec.GetInputPort("body_poses").FixValue(ctx, poses)
    # A detection of the rover itself, and nothing on the link.
    rec.GetInputPort("obstacles_lidar").FixValue(ctx, ObstacleList((_obstacle((0.1, 0.0), stamp=0.5),)))
    rec.GetInputPort("obstacles_v2i").FixValue(ctx, ObstacleList())
    ctx.SetTime(0.5)
    rec.CalcForcedDiscreteVariableUpdate(ctx, ctx.get_mutable_discrete_state())
    assert np.all(np.isinf(rec.GetOutputPort("first_found_s").Eval(ctx)))
    # The agent, 0.3 m off its centre: credited at this time, and never later.
    rec.GetInputPort("obstacles_v2i").FixValue(ctx, ObstacleList((_obstacle((1.75, 2.3), "camera", 0.9),)))
    ctx.SetTime(1.0)
    state = ctx.get_mutable_discrete_state()
    rec.CalcForcedDiscreteVariableUpdate(ctx, state)
    ctx.SetTime(1.5)
    rec.CalcForcedDiscreteVariableUpdate(ctx, ctx.get_mutable_discrete_state())
    found = rec.first_found(ctx)
    assert found["v2i"] == [1.0] and np.isinf(found["lidar"][0])


def test_low_light_gain_restores_the_exposure_and_amplifies_the_noise():
    img = np.full((64, 64, 4), 120, np.uint8)
    noise = ReadNoise(2.0, (64, 64, 3), seed=0).frame(0)
    bright, dark = expose(img, 1.0, noise), expose(img, 0.35, noise)
    assert abs(dark.mean() - bright.mean()) < 3.0
    assert dark.std() == pytest.approx(bright.std() / 0.35, rel=0.15)
    # Past the gain limit the image stays dark.
    from lbdrake.perception.camera_detector import MAX_GAIN

    assert expose(img, 0.02, noise).mean() == pytest.approx(120 * 0.02 * MAX_GAIN, abs=3.0)


@pytest.mark.parametrize("policy", POLICIES)
def test_meshcat_shows_what_the_policy_uses(policy):
    # The controller's lamp and prediction bars always; each hidden approach's conflict zone; the
    # pole camera's frustum exactly when the policy is connected; a phantom per approach exactly
    # when it is cautious.
    p = Policy.of(policy)
    meshcat = Meshcat()
    scenario = load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", [f"policy: {policy}", *ORACLE])
    build(scenario, meshcat=meshcat)
    assert meshcat.HasPath("/controller/mode") and meshcat.HasPath("/controller/prediction/0")
    assert scenario.occlusion_approaches
    for a in scenario.occlusion_approaches:
        assert meshcat.HasPath(f"/junction/conflict_zone/{a.name}")
        assert meshcat.HasPath(f"/controller/phantom/{a.name}") == (p.caution is not Caution.OFF)
    assert meshcat.HasPath("/infrastructure/camera_frustum") == p.connected


def test_meshcat_extras_on_sensor_perception():
    meshcat = Meshcat()
    scenario = load_scenario(
        SCENARIOS / "blind_corner.yaml", "condition_3", ["policy: connected_cautious", "ego.stereo.mode: fast"]
    )
    build(scenario, meshcat=meshcat)
    for path in (
        "/controller/mode",
        "/controller/prediction/0",
        "/controller/phantom/cross_road",
        "/junction/conflict_zone/cross_road",
        "/infrastructure/camera_frustum",
    ):
        assert meshcat.HasPath(path), path


def _fed(built, port_name: str) -> bool:
    port = built.controller.GetInputPort(port_name)
    return (built.controller, port.get_index()) in built.diagram.connection_map()


@pytest.mark.parametrize("policy", POLICIES)
def test_policies_build_on_the_oracle_reference(policy):
    # Caution needs the occlusion monitor, which feeds the controller's visible_length; a
    # connected policy has the V2I link, which feeds its v2i_stats. The oracle needs no stereo
    # camera: a cautious policy relies on the lidar.
    p = Policy.of(policy)
    built = build(load_scenario(SCENARIOS / "blind_corner.yaml", "condition_3", [f"policy: {policy}", *ORACLE]))
    names = {s.get_name() for s in built.diagram.GetSystems()}
    cautious = p.caution is not Caution.OFF
    assert ("occlusion_monitor" in names) == cautious and _fed(built, "visible_length") == cautious
    assert ("v2i_link" in names) == p.connected and _fed(built, "v2i_stats") == p.connected
    assert "stereo_depth" not in names and _fed(built, "obstacles") and _fed(built, "ego_state")


def test_a_rover_held_by_caution_alone_ends_the_run():
    from lbdrake.sim.outcome import STANDSTILL_SPEED
    from lbdrake.sim.runner import simulate

    hold_s = 2.0
    scenario = load_scenario(
        SCENARIOS / "blind_corner.yaml",
        "condition_3",
        [
            "policy: onboard_cautious",
            *ORACLE,
            f"simulation: {{duration_s: 10.0, end_when_junction_cleared: true, end_after_caution_standstill_s: {hold_s}}}",
        ],
    )
    result = simulate(scenario, name="condition_3")
    o = result.outcome
    # Nothing on the rover can vouch for the lane at RC-car height: it waits short of it.
    assert o.end_reason == "held by caution" and not o.collision and o.junction_clear_s is None
    # The run ends hold_s after the rover came to rest held by caution (the rule is checked at
    # the controller's rate, the logs at theirs), well before the 10 s duration.
    t, x = result.series["ego_state"]
    ts, status = result.series["controller_status"]
    k = np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 1)  # the status at each t
    held = (np.hypot(x[3], x[4]) < STANDSTILL_SPEED) & (ControllerStatus(status).threat_id[k] == ThreatMarker.CAUTION)
    assert held[-1]
    last_not_held = np.flatnonzero(~held)
    since = t[last_not_held[-1] + 1] if len(last_not_held) else t[0]
    tol = (
        1.0 / scenario.controller.rate_hz
        + 1.0 / scenario.simulation.log_rate_hz
        + scenario.simulation.plant_time_step_s
    )
    assert o.sim_time_s == pytest.approx(since + hold_s, abs=tol)
    assert o.sim_time_s < scenario.simulation.duration_s
