"""Stop or go at the blind corner (issue 13, defect 3): condition 1, connected policy, the rover at
3.0 m/s on the simulated sensors. From the start the rover can no longer stop short of the RC car's
lane, but at cruise it clears the lane well before the car arrives: it must drive through. (On
today's main it braked, came to rest in the car's lane and was hit.)"""

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.control.collision_aware_controller import ControllerStatus, Decision, Mode
from lbdrake.scenario import load_scenario
from lbdrake.sim.outcome import STANDSTILL_SPEED
from lbdrake.sim.runner import simulate
from lbdrake.vehicle.vehicle_forces import stopping_distance

FILE = SCENARIOS / "blind_corner.yaml"
CRUISE_MPS = 3.0


@pytest.fixture(scope="module")
def run():
    s = load_scenario(
        FILE,
        "condition_1",
        [
            "policy: connected",
            "perception_source: sensors",
            f"ego.cruise_speed_mps: {CRUISE_MPS}",
            "ego.stereo.mode: fast",
            "simulation.duration_s: 2.5",
            "simulation.end_when_junction_cleared: true",
        ],
    )
    return s, simulate(s, name="condition_1")


def _lane(result):
    """The RC car's lane across the rover's path (it drives -y along a constant x): its x edges."""
    car = result.built.agents[0]
    x_lane = float(car.path.points[0][0])
    assert car.path.points[0][0] == car.path.points[-1][0]
    return x_lane - car.half_width, x_lane + car.half_width


def test_the_physics_says_go_through(run):
    s, result = run
    ego, car = result.built.ego, result.built.agents[0]
    x_near, x_far = _lane(result)
    # Rover: its front starts at start_s_m on a path along +x from the blind corner (x = 0), at cruise.
    x_front, x_rear = s.ego.start_s_m, s.ego.start_s_m - ego.half_length - ego.rear_length
    cfg, dyn = s.controller, s.ego.dynamics
    need = stopping_distance(CRUISE_MPS, dyn, s.friction_mu) + CRUISE_MPS / cfg.rate_hz + cfg.stop_margin_m
    # Stopping short of the lane is impossible already at t = 0 (the car is seen later), even
    # without the safety distance: 2.65 m free, 2.91 m needed.
    assert x_near - x_front < need
    # Driving on at cruise, the rear clears the lane's far edge before the car's front reaches the
    # rover's side (its front starts start_s_m before its path's first point, at constant speed),
    # by more than the controller's margins: go margin and safety distance at the car's speed.
    t_clear = (x_far - x_rear) / CRUISE_MPS
    y_car_front = car.path.points[0][1] - s.agents[0].start_s_m
    t_car = (y_car_front - ego.half_width) / s.agents[0].speed_mps
    assert t_clear + cfg.go_margin_s + cfg.safety_distance_m / s.agents[0].speed_mps < t_car
    assert t_car - t_clear == pytest.approx(0.54, abs=0.01)  # the 0.54 s


def test_the_rover_goes_through_ahead_of_the_rc_car(run):
    s, result = run
    o = result.outcome
    assert not o.collision and o.end_reason == "junction cleared"
    ts, status = result.series["controller_status"]
    st = ControllerStatus(status)
    # Until its rear has cleared the car's lane it never stops: wherever it predicted a conflict
    # with the car it decided to go through (with the car placed by its ground contact, the 0.54 s
    # lead may also predict no conflict at all). (Beyond the lane the far wall ends its path.)
    t_e, x_e = result.series["ego_state"]
    rear = np.interp(ts, t_e, x_e[0]) - result.built.ego.rear_length
    before = rear < _lane(result)[1]
    assert not np.any(before & (st.mode == Mode.STOP))
    assert np.all((st.decision == Decision.NONE) | (st.decision == Decision.GO_THROUGH))
    # Never at rest with its footprint over the car's lane.
    ego = result.built.ego
    t, x = result.series["ego_state"]
    x_near, x_far = _lane(result)
    over_lane = (x[0] + ego.half_length > x_near) & (x[0] - ego.rear_length < x_far)
    assert not np.any(over_lane & (np.hypot(x[3], x[4]) < STANDSTILL_SPEED))
    # Its rear was past the lane's far edge before the car's front reached the rover's side.
    assert x[0][-1] - ego.rear_length >= x_far
    t_through = t[np.argmax(x[0] - ego.rear_length >= x_far)]
    tc, xc = result.series["rc_car_state"]
    car = result.built.agents[0]
    reached = xc[1] - car.half_length <= ego.half_width
    assert not np.any(reached & (tc <= t_through))
