"""One short closed-loop run per policy on condition 3 (seed 003's collision case), on sensor
perception (lidar + stereo on the rover; OpenCV detection, homography, MLR and tracking on the
pole camera's renders) and the EKF, at the default latencies."""

import math

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.control.caution import stop_short_speed
from lbdrake.scenario import ScenarioError, load_scenario
from lbdrake.sim.runner import simulate

FILE = SCENARIOS / "blind_corner.yaml"
FAST = ["ego.stereo.mode: fast"]
AT_REST_MPS = 0.02  # below this the rover counts as standing


def _simulate(policy, duration=3.0, *extra):
    s = load_scenario(
        FILE, "condition_3", [f"policy: {policy}", f"simulation.duration_s: {duration}"] + FAST + list(extra)
    )
    return s, simulate(s, name="condition_3")


def _run(policy, duration=3.0, *extra):
    return _simulate(policy, duration, *extra)[1].outcome


def _in_flight_at_most(link) -> int:
    """Messages still on their way at the end of a run: those sent within the last latency."""
    return math.ceil(link.latency_s * link.rate_hz - 1e-9)


def test_unknown_policy_names_the_field():
    with pytest.raises(ScenarioError, match="blind_corner.yaml: scenario 'condition_3'.*policy"):
        load_scenario(FILE, "condition_3", ["policy: reckless"])


def test_policy_onboard_collides():
    o = _run("onboard", 3.0)
    assert o.perception_source == "sensors" and o.localization == "ekf"
    assert o.collision and o.collision_with == "rc_car"


def test_policy_onboard_cautious_stops_short_of_the_hidden_lane():
    s, result = _simulate("onboard_cautious", 6.0)
    o = result.outcome
    assert not o.collision
    assert o.slow_onset_s is not None and o.slow_onset_s < 1.5
    assert o.min_gap_m > 0.1
    # It never passes caution's stop point: its front caution_margin_m before the hidden lane's
    # edge (conflict point less the phantom's half width); 3 cm: the EKF's error (about 1 cm)
    # and the 0.02 m/s the speed may run above the limit. It may stop earlier for the RC car
    # crossing, then creeps on along the limit: from room r the stop-short speed is about
    # r / (t_e + t_d + t_r) (it could learn of a phantom only the pipeline's latency t_d after
    # it came wholly into view), so following it the room would close exponentially, for ever.
    # Where the limit falls below the creep floor it stops instead, and holds: by the end (6 s;
    # the creep after a stop for the RC car takes most of a second) it stands where the limit
    # is under twice the floor, short of the stop point.
    cfg, ego = s.controller, result.built.ego
    s_stop = ego.path.project(s.occlusion_approaches[0].lane[0])[0] - cfg.phantom_half_width_m - cfg.caution_margin_m
    t, x = result.series["ego_state"]
    s_front = np.array([ego.path.project(p)[0] for p in x[:2].T]) + ego.half_length
    speed = np.hypot(x[3], x[4])
    assert np.any(speed < AT_REST_MPS)
    assert s_front.max() <= s_stop + 0.03
    room = s_stop - s_front[-1]
    assert 0.0 < room < 0.1 and speed[-1] < AT_REST_MPS
    controller = result.built.controller
    assert stop_short_speed(room, controller.rover_limits, controller.phantom.emerging_s) < 2 * cfg.creep_floor_mps


def test_policy_connected_brakes_for_the_camera_track():
    s, result = _simulate("connected", 3.0)
    o = result.outcome
    assert not o.collision and o.stopped and o.brake_cause == "rc_car"
    assert o.v2i_delivered > 0 and o.v2i_lost == 0
    # The default link loses nothing and has no jitter: one message per period, every one
    # delivered but those still in flight at the end, none overtaken.
    link = s.v2i
    assert link.loss == 0 and link.burst_enter == 0 and link.jitter_s == 0
    assert abs(o.v2i_sent - o.sim_time_s * link.rate_hz) <= 1
    assert 0 <= o.v2i_sent - o.v2i_delivered <= _in_flight_at_most(link)
    assert o.v2i_stale == 0
    # From the pole camera's first track: the camera frame, its processing (none: the detector
    # tracks as a frame arrives), the wait for the link's next message, its latency, and one
    # control period.
    bound = 1 / s.infrastructure_camera.rate_hz + 1 / link.rate_hz + link.latency_s + 1 / s.controller.rate_hz
    assert o.response_basis == "first report" and o.pole_camera_found_s is not None
    assert 0 < o.response_time_s <= bound + 1e-6


def test_policy_connected_cautious_survives_a_lossy_link():
    s, result = _simulate("connected_cautious", 3.0, "v2i.loss: 0.5", "v2i.latency_s: 0.3")
    o = result.outcome
    assert not o.collision
    assert o.v2i_lost > 0
    # Half the messages lost (binomial, 4 sigma); the rest delivered unless still in flight.
    n = o.v2i_sent
    assert o.v2i_lost == pytest.approx(s.v2i.loss * n, abs=4 * math.sqrt(n * s.v2i.loss * (1 - s.v2i.loss)))
    assert 0 <= n - o.v2i_lost - o.v2i_delivered <= _in_flight_at_most(s.v2i)


def test_policy_connected_cautious_gets_through_on_half_second_old_v2i():
    # Every message is older than v2i_fresh_s: the camera's stretch of the lane, less what a phantom
    # could have covered since, still lets the rover through (it used to wait for ever).
    o = _run(
        "connected_cautious",
        8.0,
        "v2i.latency_s: 0.45",
        "simulation.end_when_junction_cleared: true",
        "perception_source: oracle",
        "localization: ground_truth",
    )
    assert not o.collision and o.end_reason == "junction cleared"
