"""Agent kinematics of the feasibility analysis: the driver's profiles through the actuator."""

import numpy as np
import pytest

from lbdrake.analysis.motion import agent_arc_lengths
from lbdrake.control.path import Path
from lbdrake.vehicle.path_driver import SpeedProfile
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig

PATH = Path([[1.75, 12.0], [1.75, -12.0]])
RC_CAR = VehicleDynamicsConfig(
    wheelbase_m=0.3,
    cg_to_front_axle_m=0.15,
    max_accel_mps2=4.0,
    max_decel_mps2=4.0,
    dead_time_s=0.02,
    lag_time_constant_s=0.05,
)


def test_a_constant_profile_is_exact():
    t, s = agent_arc_lengths(PATH, -2.0, 2.975, SpeedProfile(), RC_CAR, 0.85, 5.0)
    assert np.interp(1.3, t, s) == pytest.approx(-2.0 + 2.975 * 1.3)


def test_from_rest_stays_below_full_acceleration_and_reaches_its_speed():
    v = 3.0
    t, s = agent_arc_lengths(PATH, 0.0, v, SpeedProfile(kind="from_rest"), RC_CAR, 0.85, 5.0)
    a = min(RC_CAR.max_accel_mps2, 0.85 * 9.81)
    assert np.all(s <= 0.5 * a * t**2 + 1e-9) and np.all(s <= v * t + 1e-9)
    assert (s[-1] - s[-2]) / (t[-1] - t[-2]) == pytest.approx(v, rel=1e-3)


def test_stop_and_go_stands_for_its_duration_past_its_stop_point():
    profile = SpeedProfile(kind="stop_and_go", stop_at_s_m=5.0, stop_duration_s=1.0)
    t, s = agent_arc_lengths(PATH, 0.0, 3.0, profile, RC_CAR, 0.85, 8.0)
    u = np.diff(s) / np.diff(t)
    standing = u < 0.05  # the driver's standstill test
    assert standing.sum() * (t[1] - t[0]) >= profile.stop_duration_s
    assert s[1:][standing].min() >= profile.stop_at_s_m  # it stops once the point is reached
    assert u[-1] == pytest.approx(3.0, rel=1e-3)


def test_braking_travel_ends_at_the_stopping_distance():
    from lbdrake.analysis.motion import braking_travel
    from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig

    d, mu, v = VehicleDynamicsConfig(), 0.85, 2.0
    a = min(mu * 9.81, d.max_decel_mps2)
    tau = d.lag_time_constant_s
    hand = v * d.dead_time_s + v * tau - a * tau**2 / 2 + v**2 / (2 * a)
    assert braking_travel(v, 10.0, d, mu) == pytest.approx(hand, abs=1e-6)
    # During the dead time it rolls on at v; it is at rest some v / a + tau after the dead time.
    assert braking_travel(v, d.dead_time_s, d, mu) == pytest.approx(v * d.dead_time_s)
    t_rest = d.dead_time_s + v / a + tau
    assert braking_travel(v, t_rest + 0.05, d, mu) == pytest.approx(braking_travel(v, t_rest + 1.0, d, mu), abs=1e-6)
    assert braking_travel(v, t_rest - 0.2, d, mu) < hand - 1e-3
