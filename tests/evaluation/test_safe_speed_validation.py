"""safe-speed --validate (lbdrake/evaluation/safe_speed_validation.py): the worst-case timings are
where the analysis puts them, their verdicts follow the stopping physics, and in closed loop a
rover at 1.2 x the physical limit is hit where the analysis says so while one at 0.9 x is not."""

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.analysis.safe_speed import body_pose
from lbdrake.control.path import Path
from lbdrake.errors import ScenarioError
from lbdrake.evaluation.safe_speed_study import policy_profiles
from lbdrake.evaluation.safe_speed_validation import (
    HIDDEN_BY_M,
    _verdicts,
    check_validation,
    constant_speed_band,
    timings,
    trial_of,
)
from lbdrake.evaluation.trials import run_trial
from lbdrake.scenario import load_scenario

FILE = SCENARIOS / "blind_corner.yaml"
# Seed 003's junction with a pedestrian down the hidden arm: tall enough for the lidar, so the
# limit is interior (the RC car has none onboard: tests/analysis/test_safe_speed.py).
PEDESTRIAN = (
    "agents[0].name: pedestrian",
    "agents[0].model: package://lbdrake/pedestrian.sdf",
    "agents[0].speed_mps: 1.4",
)


@pytest.fixture(scope="module")
def onboard():
    profiles, info = policy_profiles(FILE, "condition_3", PEDESTRIAN, "onboard", 0.1)
    return profiles[0], info


def test_each_worst_case_puts_the_agent_just_beyond_the_seen_lane_as_the_rover_passes(onboard):
    p, info = onboard
    rover, s = info["rover"], info["scenario"]
    agent_path = Path(s.agents[0].path)
    s_cross = agent_path.project(s.occlusion_approaches[0].lane[0])[0]
    plan = timings("onboard", p, info, 3)
    assert {t.label for t in plan} == {"0.9 v*", "1.2 v*"}
    for t in plan:
        t_k = (t.s_m + rover.half_length_m - t.ego_start_s_m) / t.speed_mps  # the rover's body at s_k
        assert t_k >= 1.5 - 1e-9  # after its run-up
        front = t.agent_start_s_m + 1.4 * t_k
        assert s_cross - front == pytest.approx(t.seen_m + HIDDEN_BY_M, abs=1e-3)
        k = int(np.argmin(np.abs(p.s - t.s_m)))
        assert t.seen_m == p.seen_m[k, 0]


def test_the_verdicts_follow_the_stopping_distance_and_the_limit(onboard):
    p, info = onboard
    rover = info["rover"]
    lo, site = constant_speed_band(p, info["conflict_s"], rover)
    assert 0.0 < lo < 0.9 * site and site < 5.0
    # The controller's v* (its margin, and speeding up to cruise once it may go) is below it.
    assert p.cruise_limit()[0] <= site + 1e-9
    # The band's top is safe everywhere and 1 cm/s more is not somewhere.
    assert not np.any(_verdicts(p, info["conflict_s"], rover, site) > 0)
    assert np.any(_verdicts(p, info["conflict_s"], rover, site + 0.01) > 0)
    plan = timings("onboard", p, info, 3)
    slow = [t for t in plan if t.label == "0.9 v*"]
    fast = [t for t in plan if t.label == "1.2 v*"]
    assert all(t.speed_mps == pytest.approx(0.9 * site, abs=1e-3) for t in slow)
    assert not any(t.predicted_collision for t in slow)
    assert fast and all(t.predicted_collision for t in fast)
    # By hand where 1.2 v* is timed: from the moment the agent's front can come into view it
    # takes v (t_e + t_d + t_r) + v^2 / 2a to stop (t_e: its length at its speed; t_d the
    # lidar's 0.4 s where it sees to the edge of the onboard view, else the stereo camera's
    # 0.5 s or the lidar's once the agent has walked to its view), more than the room to the
    # agent's lane.
    t_e = 2 * p.agent.half_length_m / p.agent.speed_mps
    lidar_s, stereo_s = info["coverage"].channel_detection_s
    assert 0.1 < t_e < 0.5 and (lidar_s, stereo_s) == pytest.approx((0.4, 0.5))
    for t in fast:
        X_WB = body_pose(info["path"], t.s_m, info["z_WB"])
        lidar_m, stereo_m = (info["monitor"].visible_lengths_from(X_WB, 1.7, [c])[0] for c in info["monitor"].coverages)
        edge = max(lidar_m, stereo_m)
        t_d = lidar_s if lidar_m >= edge else min(stereo_s, (edge - lidar_m) / 1.4 + lidar_s)
        D = info["conflict_s"][0] - (t.s_m + rover.half_length_m) - p.agent.half_width_m
        v = t.speed_mps
        assert v * (t_e + t_d + rover.response_s) + v * v / (2 * rover.decel_mps2) > D


def test_in_closed_loop_0p9_times_the_limit_is_not_hit_and_1p5_times_is_next_to_the_lane(onboard):
    # 0.9 v* at its worst timing stays clear. The limit is on the safe side (it counts the
    # pedestrian's emergence in full: README "Safe speed"), yet not vacuous: at 1.5 v*, timed at
    # the position nearest the lane, the pedestrian is hit.
    p, info = onboard
    slow = timings("onboard", p, info, 1, factors=(0.9,))
    fast = timings("onboard", p, info, 2, factors=(1.5,))
    nearest = max(fast, key=lambda t: t.s_m)
    records = {t.label: run_trial(trial_of(t, FILE, "condition_3", PEDESTRIAN)) for t in (*slow, nearest)}
    assert all(r["status"] == "ok" for r in records.values()), records
    assert not records["0.9 v*"]["collision"]
    assert records["0.9 v*"]["stopped"] or records["0.9 v*"]["junction_clear_s"] is not None
    assert nearest.predicted_collision
    assert records["1.5 v*"]["collision"] and records["1.5 v*"]["collision_with"] == "pedestrian"


def test_where_the_camera_lets_it_through_anywhere_the_nearest_positions_are_timed(onboard):
    profiles, info = policy_profiles(FILE, "condition_3", PEDESTRIAN, "connected", 0.25)
    p = profiles[0]
    plan = timings("connected", p, info, 3)
    assert {t.label for t in plan} == {"0.9 cap", "1.2 cap"}
    assert not any(t.predicted_collision for t in plan)
    # The last positions before the rover is committed (its front at the agent's lane: no margin),
    # the agent beyond all it can see of the lane.
    for speed in {t.speed_mps for t in plan}:
        defined = p.s[~np.isnan(_verdicts(p, info["conflict_s"], info["rover"], speed))]
        mine = sorted(round(t.s_m, 6) for t in plan if t.speed_mps == speed)
        assert mine == sorted(round(float(v), 6) for v in defined[-3:])
    assert all(t.seen_m == pytest.approx(float(np.max(p.seen_m[:, 0]))) for t in plan)
    # The pole camera freezes so that its data is v2i_fresh_s old as the rover passes s_k (the
    # age the analysis counts), and the reactive rover's own caution stays off all run.
    fresh = load_scenario(FILE, "condition_3").controller.v2i_fresh_s
    rover = info["rover"]
    for t in plan:
        t_k = (t.s_m + rover.half_length_m - t.ego_start_s_m) / t.speed_mps
        assert t.camera_frozen_from_s == pytest.approx(t_k - fresh, abs=1e-3)
        trial = trial_of(t, FILE, "condition_3", PEDESTRIAN)
        s = load_scenario(FILE, "condition_3", list(trial.overrides))
        (fault,) = s.faults
        assert (fault.target, fault.kind, fault.start_s) == ("pole_camera", "freeze", t.camera_frozen_from_s)
        assert s.controller.v2i_lost_s > s.simulation.duration_s and trial.key.endswith("_frozen")
    assert all(t.camera_frozen_from_s < 0 for t in timings("onboard", *onboard, 1))


def test_the_validation_times_one_constant_speed_agent():
    two = load_scenario(FILE, "condition_3", ["agents: [{name: a}, {name: b, start_s_m: -8.0}]"])
    with pytest.raises(ScenarioError, match=r"field 'agents'.*has 2"):
        check_validation(two)
    stop_go = load_scenario(FILE, "condition_3", ["agents[0].profile.kind: stop_and_go"])
    with pytest.raises(ScenarioError, match=r"agents\[0\].profile.kind"):
        check_validation(stop_go)
    faulty = load_scenario(FILE, "condition_3", ["faults: [{target: lidar, kind: blackout, start_s: 1.0}]"])
    with pytest.raises(ScenarioError, match=r"field 'faults'.*1 faults"):
        check_validation(faulty)
