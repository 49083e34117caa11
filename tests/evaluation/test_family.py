"""The scenario family: its file is the module's, it spans what the issue lists, agents are
timed from the geometry, and a short subset runs in closed loop (the whole family is
`lbdrake reproduce family`)."""

import math

import pytest

from conftest import DIAGRAMS
from lbdrake.control.path import Path
from lbdrake.evaluation import family
from lbdrake.scenario import load_scenario


def test_the_family_file_is_the_one_the_module_writes():
    assert (DIAGRAMS / family.FAMILY_FILE).read_text() == family.family_yaml()


def test_the_family_spans_every_variation_the_issue_lists():
    cases = family.CASES
    assert len(cases) >= 30
    assert {c.policy for c in cases} == {"onboard", "onboard_cautious", "connected", "connected_cautious"}
    assert {c.kind for c in cases} == {"L", "T", "X"} and {c.side for c in cases} == {"left", "right"}
    assert min(c.setback_m for c in cases) == 0.5 and max(c.setback_m for c in cases) == 2.0
    assert {c.lidar for c in cases} == {"VLP-16", "Pandar40", "Livox-HAP"}
    assert {k for c in cases for k in c.agents} == {"rc_car", "rc_car_foam", "pedestrian", "small_car"}
    assert {len(c.agents) for c in cases} == {1, 2, 3}
    assert min(c.rover_speed_mps for c in cases) == 1.2 and max(c.rover_speed_mps for c in cases) == 3.0
    assert any(c.parked_car for c in cases) and any(not c.parked_car for c in cases)


@pytest.mark.parametrize(
    "name", ["seed003_onboard", "rover_3p0_connected", "two_agents_connected", "l_junction_connected"]
)
def test_each_agent_reaches_the_rovers_path_its_lead_before_the_rover_reaches_its_lane(name):
    s = load_scenario(DIAGRAMS / family.FAMILY_FILE, name)
    rover = Path(s.ego.path)
    t_rover_centre = None
    for k, a in enumerate(s.agents):
        agent = Path(a.path)
        s_rover, s_agent = rover.crossing(agent)
        # The rover's centre reaches the crossing: (crossing - (front start - half length)) / v.
        t_rover_centre = (s_rover - (s.ego.start_s_m - family.ROVER_HALF_LENGTH_M)) / s.ego.cruise_speed_mps
        half = family.AGENT_KINDS[
            next(kind for kind in family.AGENT_KINDS if a.model == family.AGENT_KINDS[kind]["model"])
        ]["half_length_m"]
        t_agent_centre = (s_agent - (a.start_s_m - half)) / a.speed_mps
        assert t_agent_centre == pytest.approx(t_rover_centre - family.LEAD_S + family.FOLLOW_S * k, abs=2e-3)
    assert t_rover_centre is not None and math.isfinite(t_rover_centre)


def test_seed003_timing_is_condition_3s():
    # The family's seed 003 case puts the RC car where the hand-written condition 3 does (4.5 m
    # before the corner, to the lead's rounding): the rule reproduces the paper's set-up.
    s = load_scenario(DIAGRAMS / family.FAMILY_FILE, "seed003_onboard")
    assert s.agents[0].start_s_m == pytest.approx(-4.5, abs=0.05) and s.ego.start_s_m == -0.5


def test_a_short_family_subset_in_closed_loop(tmp_path):
    cases = [c for c in family.CASES if c.name in ("seed003_onboard", "seed003_connected_cautious")]
    records = {(r["stack"], r["case"]): r for r in family.run_family(tmp_path, cases, jobs=1, progress=lambda m: None)}
    onboard, cautious = records[("sensors", "seed003_onboard")], records[("sensors", "seed003_connected_cautious")]
    assert family.outcome_class(onboard) == "collision"  # seed 003 table 2, condition 3
    assert family.outcome_class(cautious) == "cleared" and cautious["ghost_reactions"] == 0
    assert cautious["junction_clear_s"] <= cautious["last_agent_exit_s"] + family.CLEAR_AFTER_S
    for case in cases:
        assert family.outcome_class(records[("oracle", case.name)]) == family.outcome_class(
            records[("sensors", case.name)]
        )
    # Resumes: nothing runs again.
    again = family.run_family(tmp_path, cases, jobs=1, progress=lambda m: None)
    assert sorted(r["wall_time_s"] for r in again) == sorted(r["wall_time_s"] for r in records.values())
    # The checks use the run's own controller settings, recorded with it.
    assert (
        cautious["safety_distance_m"]
        == load_scenario(DIAGRAMS / family.FAMILY_FILE, "seed003_connected_cautious").controller.safety_distance_m
    )


def test_the_checks_read_the_runs_own_safety_distance_and_resume_hysteresis():
    case = next(c for c in family.CASES if c.name == "seed003_connected")

    class Exp:  # stopping short was feasible
        agents = (type("E", (), {"stop_feasible": True})(),)
        avoidable = True

    rec = dict(
        status="ok",
        collision=False,
        junction_clear_s=9.0,
        last_agent_exit_s=4.0,
        end_reason="junction cleared",
        ghost_reactions=0,
        min_gap_m=0.2,
        drive_to_clear_s=3.5,
        safety_distance_m=0.1,
        resume_clear_s=2.0,
    )
    # Gap 0.2 m above its own 0.1 m safety distance; cleared 5 s after, allowed 3.5 + 2.0 s.
    assert family.check_case(case, rec, Exp()) == []
    stricter = dict(rec, safety_distance_m=0.3, resume_clear_s=1.0)
    problems = family.check_case(case, stricter, Exp())
    assert any("min gap 0.20 m" in p for p in problems) and any("allowed 4.5 s" in p for p in problems)
