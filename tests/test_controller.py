"""CollisionAwareController through its ports (FixValue, forced updates)."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from lbdrake.control.collision_aware_controller import Mode
CRUISE, SLOW, STOP = Mode.CRUISE, Mode.SLOW, Mode.STOP  # temporary: the test helper rewrites this file
from lbdrake.control.collision_aware_controller import (CollisionAwareController,
                                                        ControllerConfig, EgoGeometry)
from lbdrake.control.path import Path
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig, stopping_distance

DYN = VehicleDynamicsConfig()
MU = 0.85


def _controller(**cfg):
    c = CollisionAwareController(ControllerConfig(**cfg), Path([[-10, 0], [10, 0]]), 1.2,
                                 EgoGeometry(0.3, 0.225, DYN.wheelbase_m), max_decel_mps2=2.5,
                                 max_accel_mps2=1.5, stopping_distance=lambda v: stopping_distance(v, DYN, MU))
    return c, c.CreateDefaultContext()


def _step(c, ctx, ego, obstacles=(), t=0.0):
    ctx.SetTime(t)
    c.GetInputPort("ego_state").FixValue(ctx, ego)
    c.GetInputPort("obstacles").FixValue(ctx, AbstractValue.Make(ObstacleList(tuple(obstacles))))
    c.ExecuteForcedEvents(ctx)
    return c.GetOutputPort("command").Eval(ctx), c.GetOutputPort("status").Eval(ctx)


def _wall(x, id=7):
    return Obstacle(id=id, name="wall", source="lidar", stamp=0.0, p_W=(x, 0.0), yaw=0.0,
                    half_extents=(0.15, 3.0), static=True)


def test_clear_path_cruises_and_tracks_speed():
    c, ctx = _controller()
    cmd, status = _step(c, ctx, [0, 0, 0, 0.5, 0, 0])
    assert status[0] == CRUISE and cmd[0] > 0                 # below cruise speed: accelerate
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0])
    assert cmd[0] == pytest.approx(0.0, abs=1e-9) and cmd[1] == pytest.approx(0.0, abs=1e-9)


def test_steers_back_to_the_path():
    c, ctx = _controller()
    cmd, _ = _step(c, ctx, [0, 0.3, 0, 1.2, 0, 0])
    assert cmd[1] < 0


def test_wall_beyond_stopping_distance_is_ignored_and_within_it_stops():
    c, ctx = _controller()
    need = stopping_distance(1.2, DYN, MU) + ControllerConfig().stop_margin_m
    # Rover front at x = 0.3; wall face at x - 0.15.
    far = 0.3 + need + 0.5 + 0.15
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(far)])
    assert status[0] == CRUISE and status[2] == pytest.approx(need + 0.5, abs=0.06)
    c, ctx = _controller()
    near = 0.3 + need - 0.1 + 0.15
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(near)])
    assert status[0] == STOP and status[1] == 7 and cmd[0] == -2.5


def test_crossing_target_stops_and_distant_conflict_slows():
    c, ctx = _controller()
    # An RC car 1.2 m to the left of the path at x = 0.8, coming at 3 m/s: conflict in ~0.3 s.
    rc = Obstacle(id=3, name="rc", source="camera", stamp=0.0, p_W=(0.8, 1.2), yaw=-math.pi / 2,
                  half_extents=(0.225, 0.1), v_W=(0.0, -3.0))
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [rc])
    assert status[0] == STOP and status[1] == 3 and cmd[0] == -2.5
    # The same car 7 m away at 3 m/s: conflict in about 2 s, more than the stop needs.
    c, ctx = _controller()
    far = Obstacle(id=3, name="rc", source="camera", stamp=0.0, p_W=(2.5, 7.0), yaw=-math.pi / 2,
                   half_extents=(0.225, 0.1), v_W=(0.0, -3.0))
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [far])
    assert status[0] == SLOW and cmd[0] < 0


def test_target_that_passes_behind_is_no_risk():
    c, ctx = _controller()
    gone = Obstacle(id=3, name="rc", source="lidar", stamp=0.0, p_W=(1.5, -2.0), yaw=-math.pi / 2,
                    half_extents=(0.225, 0.1), v_W=(0.0, -3.0))
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [gone])
    assert status[0] == CRUISE


def test_hysteresis_holds_stop_until_clear_long_enough():
    c, ctx = _controller(resume_clear_s=1.0, obstacle_memory_s=0.0)
    rc = Obstacle(id=3, name="rc", source="lidar", stamp=0.0, p_W=(0.8, 1.2), yaw=-math.pi / 2,
                  half_extents=(0.225, 0.1), v_W=(0.0, -3.0))
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [rc], t=0.0)
    assert status[0] == STOP
    _, status = _step(c, ctx, [0, 0, 0, 0.0, 0, 0], [], t=0.5)
    assert status[0] == STOP
    _, status = _step(c, ctx, [0, 0, 0, 0.0, 0, 0], [], t=1.1)
    assert status[0] == CRUISE


def test_obstacle_at_rest_is_remembered_when_it_drops_out_of_view():
    c, ctx = _controller()
    parked = Obstacle(id=5, name="rc", source="lidar", stamp=0.0, p_W=(1.2, 0.0), yaw=-math.pi / 2,
                      half_extents=(0.225, 0.1))
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [parked], t=0.0)
    assert status[0] == STOP and status[4] == 1.0
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=5.0)     # out of view, long after
    assert status[0] == STOP and status[1] == 5


def test_a_track_at_rest_only_within_its_uncertainty_is_treated_as_static_but_forgotten():
    # 0.3 m/s with 0.5 m/s sigma: not known to move (no crossing predicted from noise), so the
    # rover stops short of it; but not known to stand still either: once it has been out of the
    # input for longer than the memory, it no longer holds the rover.
    c, ctx = _controller(resume_clear_s=0.0)
    ghost = Obstacle(id=7, name="", source="camera", stamp=0.0, p_W=(1.2, 0.0), yaw=0.0,
                     half_extents=(0.25, 0.12), v_W=(0.0, -0.3), velocity_sigma=0.5)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [ghost], t=0.0)
    # Treated as at rest, but not reported as staying (a lasting stop for it must not end a run).
    assert status[0] == STOP and status[1] == 7 and status[4] == 1.0 and status[7] == 0.0
    c2, ctx2 = _controller()
    _, status = _step(c2, ctx2, [0, 0, 0, 1.2, 0, 0], [_wall(1.2)], t=0.0)
    assert status[0] == STOP and status[4] == 1.0 and status[7] == 1.0     # a wall stays
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=1.0)     # within the 2 s memory
    assert status[0] == STOP
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=5.0)
    assert status[0] == CRUISE


# -- occlusion-aware caution (Autoware occlusion_spot style) ------------------------------------

def _cautious(caution, v2i_coverage_m=(), **cfg):
    # A hidden lane crosses the path at x = 2.0.
    c = CollisionAwareController(ControllerConfig(**cfg), Path([[-10, 0], [10, 0]]), 1.2,
                                 EgoGeometry(0.3, 0.225, DYN.wheelbase_m), max_decel_mps2=2.5,
                                 max_accel_mps2=1.5, stopping_distance=lambda v: stopping_distance(v, DYN, MU),
                                 caution=caution, conflict_points=[[2.0, 0.0]], response_time_s=0.15,
                                 v2i_coverage_m=v2i_coverage_m)
    return c, c.CreateDefaultContext()


def _cautious_step(c, ctx, x, visible, v2i_age=None, speed=1.2):
    c.GetInputPort("visible_length").FixValue(ctx, [visible])
    if v2i_age is not None:
        c.GetInputPort("v2i_stats").FixValue(ctx, [10, 10, 0, 0, v2i_age])
    return _step(c, ctx, [x, 0, 0, speed, 0, 0])


def test_caution_limit_lets_the_rover_stop_before_the_hidden_lane():
    cfg = ControllerConfig()
    c, ctx = _cautious("always")
    # Body at x = 1.0 (arc length 11), front at 1.3, lane edge at 2.0 - 0.15: room = 0.55 - margin.
    v = c.caution_speed(_fix(c, ctx, 0.5), 11.0, 1.2)
    room = 2.0 - 1.3 - cfg.phantom_half_width_m - cfg.caution_margin_m
    # v t_r + v^2 / (2 a) = room exactly.
    assert v * 0.15 + v * v / (2 * 2.5) == pytest.approx(room, rel=1e-9)


def _fix(c, ctx, visible):
    c.GetInputPort("visible_length").FixValue(ctx, [visible])
    return ctx


def test_caution_slows_when_the_hidden_lane_is_not_seen_far_enough():
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, 1.0, visible=0.5)      # phantom 0.5 m away: no time
    assert status[0] == SLOW and status[1] == -3                  # the phantom is the threat
    assert cmd[0] == pytest.approx(-2.5)                          # above the limit: full braking
    # Seeing far down the lane, the rover clears the junction before a phantom could arrive.
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, 1.0, visible=12.0)
    assert status[0] == CRUISE


def test_stale_v2i_turns_caution_on_and_fresh_v2i_off():
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=0.1)
    assert status[0] == CRUISE                                    # fresh V2I covers the lane
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=2.0)
    assert status[0] == SLOW and status[1] == -3                  # stale: caution as fallback
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=math.inf)
    assert status[0] == SLOW                                      # nothing ever received


def test_stale_v2i_still_vouches_for_the_cameras_stretch_less_what_a_phantom_covered_since():
    # The pole camera sees 12 m of the lane. 0.8 s old: a phantom at 3 m/s could be 2.4 m closer,
    # 9.6 m is still vouched for: the rover goes on. 4 s old: nothing is left, caution holds.
    c, ctx = _cautious("when_v2i_stale", v2i_coverage_m=[12.0])
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=0.8)
    assert status[0] == CRUISE
    c, ctx = _cautious("when_v2i_stale", v2i_coverage_m=[12.0])
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=4.0)
    assert status[0] == SLOW and status[1] == -3


def test_time_to_drive_is_response_then_comfort_acceleration_to_cruise():
    c, _ = _cautious("always")                     # response 0.15 s, comfort 1.0 m/s^2, cruise 1.2 m/s
    assert c._time_to_drive(0.5, 0.0) == pytest.approx(0.15 + math.sqrt(2 * 0.5 / 1.0))
    assert c._time_to_drive(2.0, 0.0) == pytest.approx(0.15 + 1.2 + (2.0 - 0.72) / 1.2)
    assert c._time_to_drive(2.4, 1.2) == pytest.approx(2.0)          # at cruise: d / v


def test_from_standstill_the_rover_goes_only_when_it_gets_through_before_a_phantom():
    cfg = ControllerConfig()
    x_stop = 2.0 - cfg.phantom_half_width_m - cfg.caution_margin_m - 0.3     # front at the stop point
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, x_stop, visible=0.5, speed=0.0)
    assert status[0] == SLOW and status[1] == -3 and cmd[0] <= 0.0           # held
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, x_stop, visible=12.0, speed=0.0)
    assert status[0] == CRUISE and cmd[0] > 0.0                               # 4 s of phantom: goes


def test_past_its_stop_point_a_moving_rover_is_committed():
    cfg = ControllerConfig()
    x_past = 2.0 - cfg.phantom_half_width_m - 0.1 - 0.3    # front 0.1 m from the lane, inside the margin
    c, ctx = _cautious("always")
    _, status = _cautious_step(c, ctx, x_past, visible=0.0, speed=1.0)
    assert status[0] == CRUISE                            # braking now would stop it in the lane


def test_caution_is_off_for_plain_policies_and_past_the_lane():
    c, ctx = _cautious("off")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.0)
    assert status[0] == CRUISE
    c, ctx = _cautious("always")
    _, status = _cautious_step(c, ctx, 3.0, visible=0.0)           # rear beyond the lane
    assert status[0] == CRUISE


def test_camera_track_on_the_rover_is_not_an_obstacle():
    c, ctx = _controller()
    me = Obstacle(id=500000, name="", source="camera", stamp=0.0, p_W=(-0.4, 0.5), yaw=0.0,
                  half_extents=(0.25, 0.12), v_W=(1.2, 0.0))
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [me])
    assert status[0] == CRUISE
    other = Obstacle(id=500001, name="", source="camera", stamp=0.0, p_W=(1.2, 0.0), yaw=0.0,
                     half_extents=(0.25, 0.12), v_W=(0.0, 0.0))
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [other])
    assert status[0] == STOP
