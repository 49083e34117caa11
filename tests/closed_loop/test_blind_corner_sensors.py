"""Closed loop at the blind corner on the simulated sensors (lidar, lidar + stereo), default
latencies: onboard sensing cannot see around the corner in time (condition 3); with nothing in
the way the rover stops for the far wall, braking as its dynamics say (condition 1)."""

import pytest

from conftest import SCENARIOS
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate
from lbdrake.vehicle.vehicle_forces import GRAVITY

FILE = SCENARIOS / "blind_corner.yaml"


@pytest.mark.parametrize("stereo", ["false", "true"])
def test_sensor_loop_condition_3_onboard_collides(stereo):
    # Lidar alone and lidar + stereo: neither sees around the corner in time.
    o = simulate(
        load_scenario(
            FILE, "condition_3", ["perception_source: sensors", "policy: onboard", f"ego.stereo.enabled: {stereo}"]
        )
    ).outcome
    assert o.collision and o.collision_with == "rc_car"


def test_sensor_loop_condition_1_lidar_only_stops_at_the_far_wall():
    s = load_scenario(FILE, "condition_1", ["perception_source: sensors", "ego.stereo.enabled: false"])
    o = simulate(s).outcome
    assert not o.collision and o.stopped and o.brake_cause == "far_wall"
    assert o.stop_gap_m == pytest.approx(0.6, abs=0.15)
    margin = s.controller.stop_margin_m
    assert margin == 0.6
    # From the onset speed v the rover brakes over the analytic stopping distance of its actuator
    # (dead time t_d, first-order lag tau, full deceleration a = min(mu g, a_max)):
    # v t_d + v tau - a tau^2 / 2 + v^2 / (2 a). The logged onset may trail the decision by one
    # control period (the loggers sample before the controller's update at the same instant).
    dyn = s.ego.dynamics
    a = min(s.friction_mu * GRAVITY, dyn.max_decel_mps2)
    v = o.ego_speed_at_brake_mps
    assert v == pytest.approx(s.ego.cruise_speed_mps, rel=0.02)  # braking from cruise
    tau = dyn.lag_time_constant_s
    analytic = v * dyn.dead_time_s + v * tau - 0.5 * a * tau**2 + v * v / (2 * a)
    one_period = v / s.controller.rate_hz
    assert analytic - one_period - 0.005 <= o.braking_distance_m <= analytic + 0.005
    # The stop gap: the controller brakes once the free distance to the perceived wall is its
    # stopping need plus the margin, checked every control period on a 0.02 m grid; the perceived
    # face lies at most one lidar period of travel (v / f: the detector places a scan with the pose
    # of its processing tick, a period after the capture) beyond the true one. So the rover cannot
    # stop closer than margin - v / f - 0.02.
    f = s.ego.lidars[0].resolved().rotation_rate_hz
    assert o.stop_gap_m >= margin - v / f - 0.02
