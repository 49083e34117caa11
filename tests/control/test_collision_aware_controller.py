"""CollisionAwareController through its ports (FixValue, forced updates)."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.collision_aware_controller import (
    CollisionAwareController,
    ControllerConfig,
    ControllerStatus,
    Decision,
    EgoGeometry,
    Mode,
    ThreatMarker,
    _rectangles_overlap,
    _Returns,
    _sight_lines_through_each,
)
from lbdrake.control.path import Path
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.sensors.lidar import MountConfig
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig, stopping_distance

DYN = VehicleDynamicsConfig()
MU = 0.85
EGO = EgoGeometry(0.3, 0.225, DYN.wheelbase_m)  # the rover: 0.6 x 0.45 m, 0.65 m tall
PATH = Path([[-10, 0], [10, 0]])  # 20 m; x = 0 is arc length 10


def _rover_controller(cfg: dict, **blocks):
    """The rover's controller on PATH at 1.2 m/s with ``cfg`` for its ControllerConfig and
    ``blocks`` for the block's own arguments (caution, camera, sensor positions...)."""
    c = CollisionAwareController(
        ControllerConfig(**cfg),
        PATH,
        1.2,
        EGO,
        max_decel_mps2=2.5,
        max_accel_mps2=1.5,
        stopping_distance=lambda v: stopping_distance(v, DYN, MU),
        **blocks,
    )
    return c, c.CreateDefaultContext()


def _controller(camera_position=None, camera_point_height_frac=0.5, **cfg):
    return _rover_controller(cfg, camera_position=camera_position, camera_point_height_frac=camera_point_height_frac)


def _step(c, ctx, ego, obstacles=(), t=0.0):
    ctx.SetTime(t)
    c.GetInputPort("ego_state").FixValue(ctx, ego)
    c.GetInputPort("obstacles").FixValue(ctx, AbstractValue.Make(ObstacleList(tuple(obstacles))))
    c.ExecuteForcedEvents(ctx)
    return c.GetOutputPort("command").Eval(ctx), ControllerStatus(c.GetOutputPort("status").Eval(ctx))


def _wall(x, id=7, z_range=(0.0, math.inf)):
    return Obstacle(
        id=id,
        name="wall",
        source="lidar",
        stamp=0.0,
        p_W=(x, 0.0),
        yaw=0.0,
        half_extents=(0.15, 3.0),
        static=True,
        z_range=z_range,
    )


def _need(v=1.2, cfg=ControllerConfig()):
    """The controller's stopping need at v: stopping distance, one control period, the margin."""
    return stopping_distance(v, DYN, MU) + v / cfg.rate_hz + cfg.stop_margin_m


def test_clear_path_cruises_and_tracks_speed():
    c, ctx = _controller()
    cmd, status = _step(c, ctx, [0, 0, 0, 0.5, 0, 0])
    accel, _ = cmd
    assert status.mode == Mode.CRUISE and accel > 0  # below cruise speed: accelerate
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0])
    accel, steer = cmd
    assert accel == pytest.approx(0.0, abs=1e-9) and steer == pytest.approx(0.0, abs=1e-9)


def test_steers_back_to_the_path():
    c, ctx = _controller()
    (_, steer), _ = _step(c, ctx, [0, 0.3, 0, 1.2, 0, 0])
    assert steer < 0


def test_wall_beyond_stopping_distance_is_ignored_and_within_it_stops():
    c, ctx = _controller()
    need = stopping_distance(1.2, DYN, MU) + ControllerConfig().stop_margin_m
    # Rover front at x = 0.3; wall face at x - 0.15.
    far = 0.3 + need + 0.5 + 0.15
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(far)])
    assert status.mode == Mode.CRUISE and status.free_distance_m == pytest.approx(need + 0.5, abs=0.06)
    c, ctx = _controller()
    near = 0.3 + need - 0.1 + 0.15
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(near)])
    assert status.mode == Mode.STOP and status.threat_id == 7 and cmd[0] == -2.5


def test_obstacle_above_the_rover_plus_clearance_is_passed_under():
    # A wall within the stopping need, but hanging: its bottom just above the rover's height plus
    # overhead_clearance_m (0.65 + 0.2 m) is ignored, just below it is in the way.
    cfg = ControllerConfig()
    clear = EGO.height_m + cfg.overhead_clearance_m
    near = 0.3 + _need() - 0.1 + 0.15
    c, ctx = _controller()
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(near, z_range=(clear + 0.01, 3.0))])
    assert status.mode == Mode.CRUISE and status.threat_id == ThreatMarker.NONE
    c, ctx = _controller()
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_wall(near, z_range=(clear - 0.01, 3.0))])
    assert status.mode == Mode.STOP and status.threat_id == 7 and cmd[0] == -2.5


def test_the_path_end_is_a_goal_to_stop_at():
    cfg = ControllerConfig()
    # Free distance to the goal: path length - arc length of the front + stop margin (the stop
    # need includes the margin, so the front halts at the path's end).
    c, ctx = _controller()
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0])
    assert status.free_distance_m == pytest.approx(PATH.length - (10.0 + EGO.half_length_m) + cfg.stop_margin_m)
    assert status.mode == Mode.CRUISE and status.threat_id == ThreatMarker.NONE
    # The stop begins where that distance falls to the stopping need at cruise speed.
    s_brake = PATH.length - EGO.half_length_m + cfg.stop_margin_m - _need()
    c, ctx = _controller()
    _, status = _step(c, ctx, [s_brake - 10.0 - 0.05, 0, 0, 1.2, 0, 0])
    assert status.mode == Mode.CRUISE
    c, ctx = _controller()
    cmd, status = _step(c, ctx, [s_brake - 10.0 + 0.05, 0, 0, 1.2, 0, 0])
    assert status.mode == Mode.STOP and status.threat_id == ThreatMarker.GOAL and cmd[0] == -2.5
    assert status.threat_at_rest == 1.0 and status.threat_stays == 1.0  # a goal stays: the run may end
    # Without stop_at_path_end the rover drives on past it (no obstacle: free distance capped at 1 km).
    c, ctx = _controller(stop_at_path_end=False)
    _, status = _step(c, ctx, [s_brake - 10.0 + 0.05, 0, 0, 1.2, 0, 0])
    assert status.mode == Mode.CRUISE and status.free_distance_m == 1e3


def test_crossing_target_stops_and_distant_conflict_slows():
    c, ctx = _controller()
    # An RC car 1.2 m to the left of the path at x = 0.8, coming at 3 m/s: conflict in ~0.3 s.
    rc = Obstacle(
        id=3,
        name="rc",
        source="camera",
        stamp=0.0,
        p_W=(0.8, 1.2),
        yaw=-math.pi / 2,
        half_extents=(0.225, 0.1),
        v_W=(0.0, -3.0),
    )
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [rc])
    assert status.mode == Mode.STOP and status.threat_id == 3 and cmd[0] == -2.5
    # The same car 7 m away at 3 m/s: conflict in about 2 s, more than the stop needs.
    c, ctx = _controller()
    far = Obstacle(
        id=3,
        name="rc",
        source="camera",
        stamp=0.0,
        p_W=(2.5, 7.0),
        yaw=-math.pi / 2,
        half_extents=(0.225, 0.1),
        v_W=(0.0, -3.0),
    )
    cmd, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [far])
    assert status.mode == Mode.SLOW and cmd[0] < 0


def test_target_that_passes_behind_is_no_risk():
    c, ctx = _controller()
    gone = Obstacle(
        id=3,
        name="rc",
        source="lidar",
        stamp=0.0,
        p_W=(1.5, -2.0),
        yaw=-math.pi / 2,
        half_extents=(0.225, 0.1),
        v_W=(0.0, -3.0),
    )
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [gone])
    assert status.mode == Mode.CRUISE


def _alongside(age, lateral, t_now=2.0):
    """A track driving beside the rover at its speed (1.2 m/s, +x), `lateral` m to its left,
    last measured `age` s ago: its constant-velocity prediction is level with the rover."""
    return Obstacle(
        id=4,
        name="",
        source="lidar",
        stamp=t_now - age,
        p_W=(-1.2 * age, lateral),
        yaw=0.0,
        half_extents=(0.25, 0.12),
        v_W=(1.2, 0.0),
    )


def test_older_information_predicts_a_smaller_gap():
    # Beside the rover at its speed the predicted distance stays `lateral`; the gap loses
    # prediction_sigmas x sigma_rate x (age + prediction time), least at the horizon. Lateral
    # offset chosen so that the gap reaches safety_distance_m at the horizon for a 1 s old track.
    cfg = ControllerConfig()
    r_track = math.hypot(0.25, 0.12)
    k_rate = cfg.prediction_sigmas * cfg.prediction_sigma_rate_mps
    boundary_age = 1.0
    lateral = cfg.safety_distance_m + EGO.radius + r_track + k_rate * (cfg.horizon_s + boundary_age)

    def gap(age):
        return lateral - EGO.radius - r_track - k_rate * (cfg.horizon_s + age)

    for age, mode in ((0.0, Mode.CRUISE), (boundary_age - 0.1, Mode.CRUISE), (boundary_age + 0.1, Mode.SLOW)):
        c, ctx = _controller()
        _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_alongside(age, lateral)], t=2.0)
        assert status.min_predicted_gap_m == pytest.approx(gap(age), abs=1e-6)
        # Past the boundary the conflict is near the horizon (~2.9 s): far enough to slow, not stop.
        assert status.mode == mode
        if mode == Mode.SLOW:
            assert status.threat_id == 4


def test_hysteresis_holds_stop_until_clear_long_enough():
    c, ctx = _controller(resume_clear_s=1.0, obstacle_memory_s=0.0)
    rc = Obstacle(
        id=3,
        name="rc",
        source="lidar",
        stamp=0.0,
        p_W=(0.8, 1.2),
        yaw=-math.pi / 2,
        half_extents=(0.225, 0.1),
        v_W=(0.0, -3.0),
    )
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [rc], t=0.0)
    assert status.mode == Mode.STOP
    _, status = _step(c, ctx, [0, 0, 0, 0.0, 0, 0], [], t=0.5)
    assert status.mode == Mode.STOP
    _, status = _step(c, ctx, [0, 0, 0, 0.0, 0, 0], [], t=1.1)
    assert status.mode == Mode.CRUISE


def _seen(c, ctx, ob, times, ego=(0, 0, 0, 1.2, 0, 0)):
    """Steps the controller with ``ob`` captured at each of ``times`` (one input each)."""
    status = None
    for t in times:
        _, status = _step(c, ctx, list(ego), [dc.replace(ob, stamp=t)], t=t)
    return status


def _observation_times(n, span):
    """n inputs evenly over span seconds, from t = 0."""
    return [span * k / max(n - 1, 1) for k in range(n)]


def test_obstacle_at_rest_is_remembered_when_it_drops_out_of_view():
    # Seen at one place in static_min_observations inputs over static_min_span_s: proven static.
    cfg = ControllerConfig()
    c, ctx = _controller()
    parked = Obstacle(
        id=5, name="rc", source="lidar", stamp=0.0, p_W=(1.2, 0.0), yaw=-math.pi / 2, half_extents=(0.225, 0.1)
    )
    status = _seen(c, ctx, parked, _observation_times(cfg.static_min_observations, cfg.static_min_span_s))
    assert status.mode == Mode.STOP and status.threat_at_rest == 1.0
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=5.0)  # out of view, long after
    assert status.mode == Mode.STOP and status.threat_id == 5


def test_a_track_at_rest_only_within_its_uncertainty_is_treated_as_static_but_forgotten():
    # 0.3 m/s with 0.5 m/s sigma: not known to move (no crossing predicted from noise), so the
    # rover stops short of it; but not known to stand still either: once it has been out of the
    # input for longer than the memory, it no longer holds the rover.
    c, ctx = _controller(resume_clear_s=0.0)
    ghost = Obstacle(
        id=7,
        name="",
        source="camera",
        stamp=0.0,
        p_W=(1.2, 0.0),
        yaw=0.0,
        half_extents=(0.25, 0.12),
        v_W=(0.0, -0.3),
        velocity_sigma=0.5,
    )
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [ghost], t=0.0)
    # Treated as at rest, but not reported as staying (a lasting stop for it must not end a run).
    assert (
        status.mode == Mode.STOP
        and status.threat_id == 7
        and status.threat_at_rest == 1.0
        and status.threat_stays == 0.0
    )
    c2, ctx2 = _controller()
    _, status = _step(c2, ctx2, [0, 0, 0, 1.2, 0, 0], [_wall(1.2)], t=0.0)
    assert status.mode == Mode.STOP and status.threat_at_rest == 1.0 and status.threat_stays == 1.0  # a wall stays
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=1.0)  # within the 2 s memory
    assert status.mode == Mode.STOP
    _, status = _step(c, ctx, [0.4, 0, 0, 0.0, 0, 0], [], t=5.0)
    assert status.mode == Mode.CRUISE


# -- occlusion-aware caution (Autoware occlusion_spot style) ------------------------------------


def _cautious(caution, v2i_coverage_m=(), **cfg):
    # A hidden lane crosses the path at x = 2.0.
    return _rover_controller(
        cfg, caution=caution, conflict_points=[[2.0, 0.0]], response_time_s=0.15, v2i_coverage_m=v2i_coverage_m
    )


def _v2i_stats(data_age_s):
    stats = V2iStats(np.zeros(len(V2iStats.get_fields())))
    stats.sent = stats.delivered = 10
    stats.data_age_s = data_age_s
    return stats[:]


def _cautious_step(c, ctx, x, visible, v2i_age=None, speed=1.2, t=0.0):
    c.GetInputPort("visible_length").FixValue(ctx, [visible])
    if v2i_age is not None:
        c.GetInputPort("v2i_stats").FixValue(ctx, _v2i_stats(v2i_age))
    return _step(c, ctx, [x, 0, 0, speed, 0, 0], t=t)


def test_caution_limit_lets_the_rover_stop_before_the_hidden_lane():
    cfg = ControllerConfig()
    c, ctx = _cautious("always")
    # Body at x = 1.0 (arc length 11), front at 1.3, lane edge at 2.0 - 0.15: room = 0.55 - margin.
    v = c.caution_speed(_fix(c, ctx, 0.5), 11.0, 1.2)
    room = 2.0 - 1.3 - cfg.phantom_half_width_m - cfg.caution_margin_m
    # v (t_e + t_r) + v^2 / (2 a) = room exactly, t_e: the phantom's length at its speed (the
    # block's own pipeline latency is 0: make_controller's default).
    t_e = 2 * cfg.phantom_half_length_m / cfg.phantom_speed_mps
    assert v * (t_e + 0.15) + v * v / (2 * 2.5) == pytest.approx(room, rel=1e-9)


def _fix(c, ctx, visible):
    c.GetInputPort("visible_length").FixValue(ctx, [visible])
    return ctx


def test_caution_slows_when_the_hidden_lane_is_not_seen_far_enough():
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, 1.0, visible=0.5)  # phantom 0.5 m away: no time
    assert status.mode == Mode.SLOW and status.threat_id == ThreatMarker.CAUTION  # the phantom is the threat
    assert cmd[0] == pytest.approx(-2.5)  # above the limit: full braking
    # Seeing far down the lane, the rover clears the junction before a phantom could arrive.
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, 1.0, visible=12.0)
    assert status.mode == Mode.CRUISE


def test_stale_v2i_turns_caution_on_and_fresh_v2i_off():
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=0.1)
    assert status.mode == Mode.CRUISE  # fresh V2I covers the lane
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=2.0, t=5.0)
    assert status.mode == Mode.SLOW and status.threat_id == ThreatMarker.CAUTION  # stale: caution as fallback
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=math.inf, t=5.0)
    assert status.mode == Mode.SLOW  # nothing ever received
    # Before any data the link has v2i_fresh_s from the start to deliver its first.
    fresh = ControllerConfig().v2i_fresh_s
    for t, mode in ((fresh - 0.05, Mode.CRUISE), (fresh + 0.05, Mode.SLOW)):
        c, ctx = _cautious("when_v2i_stale")
        _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=math.inf, t=t)
        assert status.mode == mode


def test_connected_falls_back_to_caution_only_once_the_link_is_lost():
    # ``connected``: stale-but-recent data (between v2i_fresh_s and v2i_lost_s) is still trusted,
    # a link silent for longer than v2i_lost_s is lost: the same caution as connected_cautious.
    cfg = ControllerConfig()
    assert cfg.v2i_fresh_s < cfg.v2i_lost_s
    between = 0.5 * (cfg.v2i_fresh_s + cfg.v2i_lost_s)
    c, ctx = _cautious("when_v2i_lost")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=between, t=5.0)
    assert status.mode == Mode.CRUISE
    c, ctx = _cautious("when_v2i_stale")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=between, t=5.0)
    assert status.mode == Mode.SLOW  # connected_cautious is stricter
    for age in (cfg.v2i_lost_s + 0.1, math.inf):
        c, ctx = _cautious("when_v2i_lost")
        _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=age, t=5.0)
        assert status.mode == Mode.SLOW and status.threat_id == ThreatMarker.CAUTION, age
    # Nothing received yet, but the run is younger than v2i_lost_s: the link is coming up.
    c, ctx = _cautious("when_v2i_lost")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=math.inf, t=0.5 * cfg.v2i_lost_s)
    assert status.mode == Mode.CRUISE


def test_stale_v2i_still_vouches_for_the_cameras_stretch_less_what_a_phantom_covered_since():
    # The pole camera sees 12 m of the lane. 0.8 s old: a phantom at 3 m/s could be 2.4 m closer,
    # 9.6 m is still vouched for: the rover goes on. 4 s old: nothing is left, caution holds.
    c, ctx = _cautious("when_v2i_stale", v2i_coverage_m=[12.0])
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=0.8, t=5.0)
    assert status.mode == Mode.CRUISE
    c, ctx = _cautious("when_v2i_stale", v2i_coverage_m=[12.0])
    _, status = _cautious_step(c, ctx, 1.0, visible=0.5, v2i_age=4.0, t=5.0)
    assert status.mode == Mode.SLOW and status.threat_id == ThreatMarker.CAUTION


def test_time_to_drive_is_response_then_comfort_acceleration_to_cruise():
    c, _ = _cautious("always")  # response 0.15 s, comfort 1.0 m/s^2, cruise 1.2 m/s
    assert c._time_to_drive(0.5, 0.0) == pytest.approx(0.15 + math.sqrt(2 * 0.5 / 1.0))
    assert c._time_to_drive(2.0, 0.0) == pytest.approx(0.15 + 1.2 + (2.0 - 0.72) / 1.2)
    assert c._time_to_drive(2.4, 1.2) == pytest.approx(2.0)  # at cruise: d / v


def test_from_standstill_the_rover_goes_only_when_it_gets_through_before_a_phantom():
    cfg = ControllerConfig()
    x_stop = 2.0 - cfg.phantom_half_width_m - cfg.caution_margin_m - 0.3  # front at the stop point
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, x_stop, visible=0.5, speed=0.0)
    assert status.mode == Mode.SLOW and status.threat_id == ThreatMarker.CAUTION and cmd[0] <= 0.0  # held
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, x_stop, visible=12.0, speed=0.0)
    assert status.mode == Mode.CRUISE and cmd[0] > 0.0  # 4 s of phantom: goes


def _at_caution_speed(v, cfg=ControllerConfig()):
    """Where the rover's body stands when its caution limit there is ``v`` (the lane seen 0.5 m):
    room = v (t_e + t_r) + v^2 / (2 a) before its stop point."""
    room = v * (2 * cfg.phantom_half_length_m / cfg.phantom_speed_mps + 0.15) + v * v / (2 * 2.5)
    return 2.0 - cfg.phantom_half_width_m - cfg.caution_margin_m - room - EGO.half_length_m


def test_below_the_creep_floor_the_rover_stops_and_holds_until_the_limit_is_twice_the_floor():
    cfg = ControllerConfig()
    floor, gain = cfg.creep_floor_mps, cfg.speed_gain_per_s
    # Standing where the limit is 1.5 floors: it drives on at the limit.
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, _at_caution_speed(1.5 * floor), visible=0.5, speed=0.0)
    assert status.threat_id == ThreatMarker.CAUTION and cmd[0] == pytest.approx(gain * 1.5 * floor, rel=1e-6)
    # Creeping at 0.03 m/s where the limit is half the floor: a stop (towards 0, not the limit).
    c, ctx = _cautious("always")
    cmd, status = _cautious_step(c, ctx, _at_caution_speed(0.5 * floor), visible=0.5, speed=0.03)
    assert status.threat_id == ThreatMarker.CAUTION and cmd[0] == pytest.approx(-gain * 0.03)
    # Held: standing where the limit is 1.5 floors it stays; at 2.5 floors it drives again.
    cmd, _ = _cautious_step(c, ctx, _at_caution_speed(1.5 * floor), visible=0.5, speed=0.0, t=0.02)
    assert cmd[0] == 0.0
    cmd, _ = _cautious_step(c, ctx, _at_caution_speed(2.5 * floor), visible=0.5, speed=0.0, t=0.04)
    assert cmd[0] == pytest.approx(gain * 2.5 * floor, rel=1e-6)
    # From standstill where the limit is half the floor it does not start; without a floor it
    # drives on at the limit.
    for creep_floor, accel in ((floor, 0.0), (0.0, gain * 0.5 * floor)):
        c, ctx = _cautious("always", creep_floor_mps=creep_floor)
        cmd, _ = _cautious_step(c, ctx, _at_caution_speed(0.5 * floor), visible=0.5, speed=0.0)
        assert cmd[0] == pytest.approx(accel, rel=1e-6, abs=1e-12)


def test_past_its_stop_point_a_moving_rover_is_committed():
    cfg = ControllerConfig()
    x_past = 2.0 - cfg.phantom_half_width_m - 0.1 - 0.3  # front 0.1 m from the lane, inside the margin
    c, ctx = _cautious("always")
    _, status = _cautious_step(c, ctx, x_past, visible=0.0, speed=1.0)
    assert status.mode == Mode.CRUISE  # braking now would stop it in the lane


def test_caution_is_off_for_plain_policies_and_past_the_lane():
    c, ctx = _cautious("off")
    _, status = _cautious_step(c, ctx, 1.0, visible=0.0)
    assert status.mode == Mode.CRUISE
    c, ctx = _cautious("always")
    _, status = _cautious_step(c, ctx, 3.0, visible=0.0)  # rear beyond the lane
    assert status.mode == Mode.CRUISE


# -- the pole camera sees the rover too (self-detection) ------------------------------------------


def test_camera_track_on_the_rover_is_not_an_obstacle():
    c, ctx = _controller()
    me = Obstacle(
        id=500000,
        name="",
        source="camera",
        stamp=0.0,
        p_W=(-0.4, 0.5),
        yaw=0.0,
        half_extents=(0.25, 0.12),
        v_W=(1.2, 0.0),
    )
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [me])
    assert status.mode == Mode.CRUISE
    other = Obstacle(
        id=500001,
        name="",
        source="camera",
        stamp=0.0,
        p_W=(1.2, 0.0),
        yaw=0.0,
        half_extents=(0.25, 0.12),
        v_W=(0.0, 0.0),
    )
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [other])
    assert status.mode == Mode.STOP


# A pole camera 8 m behind the rover on its path, 2.5 m high. Its ray through the rover's
# mid-height (0.325 m) reaches the ground 8 x 2.5 / (2.5 - 0.325) m from the pole (similar
# triangles): the rover's image box centre maps up to there, ahead of the rover.
CAMERA = (-8.0, 0.0, 2.5)
PARALLAX_END_X = CAMERA[0] + 8.0 * CAMERA[2] / (CAMERA[2] - EGO.height_m / 2)


def _camera_track(x, v_x=0.0, id=500002):
    return Obstacle(
        id=id, name="", source="camera", stamp=0.0, p_W=(x, 0.0), yaw=0.0, half_extents=(0.25, 0.12), v_W=(v_x, 0.0)
    )


def _corridor_free_distance(x_track):
    """Free distance to a track at rest on the path: its back face less the rover's front."""
    return x_track - 0.25 - EGO.half_length_m


def test_camera_tracks_along_the_rovers_parallax_segment_are_the_rover():
    cfg = ControllerConfig()
    goal = PATH.length - (10.0 + EGO.half_length_m) + cfg.stop_margin_m
    for x in (0.5 * PARALLAX_END_X, PARALLAX_END_X):
        c, ctx = _controller(camera_position=CAMERA)
        _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(x)])
        assert status.mode == Mode.CRUISE and status.free_distance_m == pytest.approx(goal)
    # Without the camera's position only the rover's own radius (+ margins) counts: the track at
    # the parallax end, standing while the rover drives, is an obstacle 0.65 m ahead: stop.
    assert EGO.radius + cfg.self_detection_margin_m < PARALLAX_END_X < EGO.radius + 2 * cfg.self_detection_margin_m
    c, ctx = _controller()
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(PARALLAX_END_X)])
    assert status.mode == Mode.STOP
    assert status.free_distance_m == pytest.approx(_corridor_free_distance(PARALLAX_END_X), abs=0.021)


def test_a_camera_that_places_bodies_by_their_foot_has_no_parallax_segment():
    # The bottom-centre image point (and the oracle's footprint) lands on the rover itself: a
    # standing track at the box-centre parallax end is then an obstacle, half way still the rover
    # only within its radius and margins.
    c, ctx = _controller(camera_position=CAMERA, camera_point_height_frac=0.0)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(PARALLAX_END_X)])
    assert status.mode == Mode.STOP
    assert status.free_distance_m == pytest.approx(_corridor_free_distance(PARALLAX_END_X), abs=0.021)
    c, ctx = _controller(camera_position=CAMERA, camera_point_height_frac=0.0)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(0.2)])
    assert status.mode == Mode.CRUISE


def test_camera_tracks_beyond_the_self_detection_margins_are_obstacles():
    cfg = ControllerConfig()
    r, m = EGO.radius, cfg.self_detection_margin_m
    # Between one and two margins beyond the segment: the rover only if it moves with it.
    x = PARALLAX_END_X + r + 1.5 * m
    c, ctx = _controller(camera_position=CAMERA)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(x)])  # standing
    assert status.free_distance_m == pytest.approx(_corridor_free_distance(x), abs=0.021)
    c, ctx = _controller(camera_position=CAMERA)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(x, v_x=1.2)])  # moving with it
    assert status.min_predicted_gap_m == 1e3  # no moving obstacle
    # Just inside two margins, moving with the rover: still the rover; just beyond: an obstacle,
    # predicted alongside at constant distance (gap less the sigma grown over the horizon).
    c, ctx = _controller(camera_position=CAMERA)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(PARALLAX_END_X + r + 2 * m - 0.05, v_x=1.2)])
    assert status.min_predicted_gap_m == 1e3
    x = PARALLAX_END_X + r + 2 * m + 0.05
    c, ctx = _controller(camera_position=CAMERA)
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_camera_track(x, v_x=1.2)])
    expected = x - r - math.hypot(0.25, 0.12) - cfg.prediction_sigmas * cfg.prediction_sigma_rate_mps * cfg.horizon_s
    assert status.min_predicted_gap_m == pytest.approx(expected, abs=1e-6)


# -- stop or go at a crossing ----------------------------------------------------------------------
# A car (0.45 x 0.2 m) crosses the rover's path (the x axis) heading -y at 3 m/s along x = x_lane;
# the rover's body is at x = 0 at cruise (1.2 m/s). Its lane is 2 x 0.1 m wide across its motion.
CAR_HALF_LENGTH, CAR_HALF_WIDTH, CAR_SPEED = 0.225, 0.1, 3.0
V_EGO = 1.2


def _crossing_car(x_lane, y0, v=CAR_SPEED, t=0.0):
    return Obstacle(
        id=9,
        name="car",
        source="camera",
        stamp=t,
        p_W=(x_lane, y0),
        yaw=-math.pi / 2,
        half_extents=(CAR_HALF_LENGTH, CAR_HALF_WIDTH),
        v_W=(0.0, -v),
    )


def _stop_room(x_lane, cfg=ControllerConfig()):
    """Body travel until the rover's front comes within safety_distance_m of the car's lane."""
    return x_lane - CAR_HALF_WIDTH - cfg.safety_distance_m - EGO.half_length_m


def _clearing_time(x_lane):
    """Until the rover's rear is past the lane's far edge, at cruise (no acceleration needed)."""
    return (x_lane + CAR_HALF_WIDTH + EGO.half_length_m) / V_EGO


def _y_arriving_after(t_arrival, cfg=ControllerConfig()):
    """Where the car's centre starts so that its front comes within safety_distance_m of the
    rover's side at t_arrival, closing at its speed plus the growth of its prediction sigma."""
    closing = CAR_SPEED + cfg.prediction_sigmas * cfg.prediction_sigma_rate_mps
    return EGO.half_width_m + cfg.safety_distance_m + CAR_HALF_LENGTH + closing * t_arrival


def _stop_or_go(x_lane, t_arrival):
    c, ctx = _controller()
    cmd, status = _step(c, ctx, [0, 0, 0, V_EGO, 0, 0], [_crossing_car(x_lane, _y_arriving_after(t_arrival))])
    # A conflict is predicted at constant speed: the old time-to-conflict rule would brake.
    assert status.min_predicted_gap_m < ControllerConfig().safety_distance_m
    return cmd, status


def test_stops_short_when_it_can_by_5_cm():
    cfg = ControllerConfig()
    x_lane = _need(V_EGO) + CAR_HALF_WIDTH + cfg.safety_distance_m + EGO.half_length_m + 0.05
    assert _stop_room(x_lane) - _need(V_EGO) == pytest.approx(0.05)
    # Clearing would also be feasible: stopping short is preferred (it holds whatever the car does).
    cmd, status = _stop_or_go(x_lane, _clearing_time(x_lane) + cfg.go_margin_s + 0.2)
    assert status.mode >= Mode.SLOW and cmd[0] < 0.0
    assert status.decision == Decision.STOP_SHORT and status.threat_id == 9


def test_goes_through_when_stopping_short_fails_by_5_cm_and_it_clears_ahead_of_the_car():
    cfg = ControllerConfig()
    x_lane = _need(V_EGO) + CAR_HALF_WIDTH + cfg.safety_distance_m + EGO.half_length_m - 0.05
    assert _stop_room(x_lane) - _need(V_EGO) == pytest.approx(-0.05)
    cmd, status = _stop_or_go(x_lane, _clearing_time(x_lane) + cfg.go_margin_s + 0.05)
    assert status.mode == Mode.CRUISE and cmd[0] >= 0.0  # no braking
    assert status.decision == Decision.GO_THROUGH and status.threat_id == 9


def test_brakes_when_it_can_neither_stop_short_nor_clear_ahead_of_the_car():
    cfg = ControllerConfig()
    x_lane = _need(V_EGO) + CAR_HALF_WIDTH + cfg.safety_distance_m + EGO.half_length_m - 0.05
    cmd, status = _stop_or_go(x_lane, _clearing_time(x_lane) + cfg.go_margin_s - 0.05)
    assert status.mode == Mode.STOP and cmd[0] == -2.5  # the lowest impact speed
    assert status.decision == Decision.NEITHER and status.threat_id == 9


def test_a_stop_held_for_a_car_it_can_now_clear_ahead_of_is_let_go():
    # First estimate: the car is fast (arrives before the rover clears): neither, full braking.
    # The next estimate is slower: the rover clears ahead of it. The hysteresis must not hold the
    # stop (resume_clear_s = 1 s): that would stand the rover in the car's lane.
    cfg = ControllerConfig()
    x_lane = _need(V_EGO) + CAR_HALF_WIDTH + cfg.safety_distance_m + EGO.half_length_m - 0.05
    y0 = _y_arriving_after(_clearing_time(x_lane) + cfg.go_margin_s + 0.05)
    c, ctx = _controller()
    _, first = _step(c, ctx, [0, 0, 0, V_EGO, 0, 0], [_crossing_car(x_lane, y0, v=2 * CAR_SPEED)])
    assert first.mode == Mode.STOP
    cmd, status = _step(c, ctx, [0, 0, 0, V_EGO, 0, 0], [_crossing_car(x_lane, y0, t=0.02)], t=0.02)
    assert status.mode == Mode.CRUISE and cmd[0] >= 0.0
    assert first.decision == Decision.NEITHER and status.decision == Decision.GO_THROUGH


def test_a_track_moving_along_the_path_gets_no_stop_or_go_decision():
    # Alongside (parallel): there is no lane to stop short of or to clear; time to conflict rules.
    cfg = ControllerConfig()
    # As in test_older_information_predicts_a_smaller_gap: a conflict at the horizon for a track
    # more than 1 s old.
    k_rate = cfg.prediction_sigmas * cfg.prediction_sigma_rate_mps
    lateral = cfg.safety_distance_m + EGO.radius + math.hypot(0.25, 0.12) + k_rate * (cfg.horizon_s + 1.0)
    c, ctx = _controller()
    _, status = _step(c, ctx, [0, 0, 0, 1.2, 0, 0], [_alongside(1.1, lateral)], t=2.0)
    assert status.mode == Mode.SLOW and status.decision == Decision.NONE


# -- memory: static on evidence, forgotten when seen through ---------------------------------------
LIDAR_B = tuple(MountConfig().xyz)  # the VLP-16 on the rover's top mount


def _memory_controller(**cfg):
    return _rover_controller(cfg, sensor_positions_B={"lidar": LIDAR_B})


def _cell(x, z_top, id=11, half=(0.1, 0.3)):
    """A static lidar obstacle on the path at x (body at 0: within the stopping need)."""
    return Obstacle(
        id=id,
        name="",
        source="lidar",
        stamp=0.0,
        p_W=(x, 0.0),
        yaw=0.0,
        half_extents=half,
        static=True,
        z_range=(0.0, z_top),
    )


def _far_wall(t, z_bottom, x=4.0, y=0.0):
    """A piece of the far wall (straight ahead by default), seen by the lidar down to z_bottom."""
    return Obstacle(
        id=12,
        name="",
        source="lidar",
        stamp=t,
        p_W=(x, y),
        yaw=0.0,
        half_extents=(0.15, 0.5),
        static=True,
        z_range=(z_bottom, 2.0),
    )


STANDING = [0, 0, 0, 0, 0, 0]
X_OBJECT = 0.3 + 0.1 + 0.4  # its near face 0.4 m in front of the rover


def test_a_static_obstacle_seen_once_is_forgotten_after_the_memory_time():
    cfg = ControllerConfig()
    c, ctx = _memory_controller(resume_clear_s=0.0)
    status = _seen(c, ctx, _cell(X_OBJECT, 1.7), [0.0], ego=STANDING)
    assert status.mode == Mode.STOP and status.threat_id == 11
    _, status = _step(c, ctx, STANDING, [], t=cfg.obstacle_memory_s - 0.1)
    assert status.mode == Mode.STOP and status.threat_id == 11
    _, status = _step(c, ctx, STANDING, [], t=cfg.obstacle_memory_s + 0.1)
    assert status.mode == Mode.CRUISE


@pytest.mark.parametrize(
    "observations, span_s, kept",
    [
        (ControllerConfig().static_min_observations, ControllerConfig().static_min_span_s, True),
        (ControllerConfig().static_min_observations - 1, ControllerConfig().static_min_span_s, False),
        (ControllerConfig().static_min_observations, ControllerConfig().static_min_span_s - 0.05, False),
    ],
)
def test_only_an_obstacle_seen_often_and_long_enough_at_one_place_is_kept_for_good(observations, span_s, kept):
    c, ctx = _memory_controller(resume_clear_s=0.0)
    _seen(c, ctx, _cell(X_OBJECT, 1.7), _observation_times(observations, span_s), ego=STANDING)
    _, status = _step(c, ctx, STANDING, [], t=10.0)
    assert (status.mode == Mode.STOP) == kept


def test_one_that_moves_between_observations_is_not_kept_for_good():
    cfg = ControllerConfig()
    c, ctx = _memory_controller(resume_clear_s=0.0)
    times = _observation_times(cfg.static_min_observations, cfg.static_min_span_s)
    for k, t in enumerate(times):  # each input a little more than the tolerance further across
        step = (cfg.static_place_tolerance_m + 0.01) * k
        _, status = _step(c, ctx, STANDING, [dc.replace(_cell(X_OBJECT, 1.7), stamp=t, p_W=(X_OBJECT, step))], t=t)
        assert status.mode == Mode.STOP and status.threat_id == 11  # still across the rover's corridor
    _, status = _step(c, ctx, STANDING, [], t=10.0)
    assert status.mode == Mode.CRUISE


def test_a_low_object_below_the_beams_close_in_stays_remembered():
    # Seed 003 §2.1.2: a 0.3 m object drops out of view close in; the far wall behind it is still
    # seen, but every ray to it passes over the object: its lowest ray at the object's far face is
    # above the object's top.
    cfg = ControllerConfig()
    z_top, half_x, wall_bottom, x_wall = 0.3, 0.1, 0.0, 4.0
    lam = (X_OBJECT + half_x) / x_wall
    assert LIDAR_B[2] + (wall_bottom - LIDAR_B[2]) * lam > z_top
    c, ctx = _memory_controller(resume_clear_s=0.0)
    times = _observation_times(cfg.static_min_observations, cfg.static_min_span_s)
    _seen(c, ctx, _cell(X_OBJECT, z_top, half=(half_x, 0.3)), times, ego=STANDING)
    for t in np.arange(times[-1] + 0.1, 10.0, 0.5):
        _, status = _step(c, ctx, STANDING, [_far_wall(t, wall_bottom, x_wall)], t=t)
        assert status.mode == Mode.STOP and status.threat_id == 11


def test_a_remembered_obstacle_the_lidar_sees_through_is_forgotten():
    # A 1.7 m cart that stood long enough to be proven static, then left: the next scan sees the
    # far wall behind it with rays through the cart's height span (the ray to the wall's bottom is
    # below 1.7 m where it crosses the cart's footprint).
    cfg = ControllerConfig()
    z_top, wall_bottom, x_wall = 1.7, 0.1, 4.0
    assert LIDAR_B[2] + (wall_bottom - LIDAR_B[2]) * (X_OBJECT - 0.1) / x_wall < z_top
    c, ctx = _memory_controller(resume_clear_s=0.0)
    times = _observation_times(cfg.static_min_observations, cfg.static_min_span_s)
    status = _seen(c, ctx, _cell(X_OBJECT, z_top), times, ego=STANDING)
    assert status.mode == Mode.STOP
    t = times[-1] + 0.1
    _, status = _step(c, ctx, STANDING, [_far_wall(t, wall_bottom, x_wall)], t=t)
    assert status.mode == Mode.CRUISE
    # A wall off to the side (its sight line passes beside the cart) proves nothing: kept.
    y_wall = 3.0
    assert y_wall * (X_OBJECT - 0.1) / x_wall > 0.3  # beside the cart's 0.3 m half width
    c, ctx = _memory_controller(resume_clear_s=0.0)
    _seen(c, ctx, _cell(X_OBJECT, z_top), times, ego=STANDING)
    _, status = _step(c, ctx, STANDING, [_far_wall(t, wall_bottom, x_wall, y_wall)], t=t)
    assert status.mode == Mode.STOP and status.threat_id == 11
    # The wall behind it captured in the same scan as the cart's last sighting proves nothing
    # (that scan saw both): only a later capture can see through where the cart was.
    c, ctx = _memory_controller(resume_clear_s=0.0)
    _seen(c, ctx, _cell(X_OBJECT, z_top), times, ego=STANDING)
    _, status = _step(c, ctx, STANDING, [_far_wall(times[-1], wall_bottom, x_wall)], t=t)
    assert status.mode == Mode.STOP and status.threat_id == 11


def test_one_capture_sees_through_exactly_the_remembered_footprints_its_sight_lines_cross():
    # The lidar 0.5 m up at the origin; a later scan returns the far wall at x = 4 (heights 0.1 to
    # 2 m). Its sight line runs along y = 0 up to the wall's near side (its centre less its
    # radius), rising from 0.3 to 1.25 m over the carts' footprints at x = 2 (lam = 0.5).
    origin = (0.0, 0.0, 0.5)
    wall = _far_wall(1.0, 0.1)
    end_x = wall.p_W[0] - wall.radius  # where the sight line stops
    low, high = 0.5 + (0.1 - 0.5) * 0.5, 0.5 + (2.0 - 0.5) * 0.5
    carts = [
        (_cell(2.0, 1.7), True),  # on the line, its height span over the rays'
        (dc.replace(_cell(2.0, 1.7), p_W=(2.0, 3.0)), False),  # beside the line
        (dc.replace(_cell(2.0, 1.7), z_range=(1.5, 1.7)), False),  # above every ray there
        (_cell(5.0, 1.7), False),  # beyond the return
        (_cell(2.0, math.inf), False),  # of unknown height: proves nothing
        (dc.replace(_cell(2.0, 1.7), yaw=math.pi / 4), True),  # turned, still across the line
        (_cell(end_x + 0.12, 1.7), False),  # past the line's end (its near face beyond it)
    ]
    assert high < 1.5 and low > 0.0  # the rays at x = 2 lie within the first cart's span, below the third's
    returns = _Returns.of([wall])
    got = _sight_lines_through_each(origin, returns, [c for c, _ in carts])
    assert got.tolist() == [want for _, want in carts]
    # Tested together or one at a time: the same answers (the controller tests a capture's
    # remembered obstacles together).
    assert [bool(_sight_lines_through_each(origin, returns, [c])[0]) for c, _ in carts] == got.tolist()
    # No later return of known height: nothing is seen through.
    assert not _sight_lines_through_each(origin, _Returns.of([]), [c for c, _ in carts]).any()
    assert not _sight_lines_through_each(
        origin, _Returns.of([dc.replace(wall, z_range=(0.1, math.inf))]), [carts[0][0]]
    ).any()


def test_a_passing_cart_reported_static_for_two_scans_does_not_hold_the_rover():
    # Issue 13 defect 2: a tall cart passing close in front, split into static cells for two
    # scans (0.1 s apart), then gone. The next scan sees the wall behind: released at once.
    # Without any return behind it: released once the memory time has passed since its last scan.
    cfg = ControllerConfig()
    assert 2 < cfg.static_min_observations
    for behind in (True, False):
        c, ctx = _memory_controller(resume_clear_s=0.0)
        status = _seen(c, ctx, _cell(X_OBJECT, 1.7), [0.0, 0.1], ego=STANDING)
        assert status.mode == Mode.STOP
        t_free = 0.2 if behind else 0.1 + cfg.obstacle_memory_s + 0.02
        for t in np.arange(0.2, t_free + 1e-9, 0.02):
            _, status = _step(c, ctx, STANDING, [_far_wall(round(t, 1), 0.1)] if behind else [], t=t)
        assert status.mode == Mode.CRUISE


def _corners(c, yaw, half):
    u, v = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    return np.array([c + i * half[0] * u + j * half[1] * v for i in (-1, 1) for j in (-1, 1)])


def _overlap_by_corners(ca, yaw_a, half_a, cb, yaw_b, half_b) -> bool:
    """Two rectangles overlap unless the corners of one lie wholly beyond the other's side on
    some edge normal (the separating-axis theorem, on the corners themselves)."""
    pa, pb = _corners(ca, yaw_a, half_a), _corners(cb, yaw_b, half_b)
    for yaw in (yaw_a, yaw_a + math.pi / 2, yaw_b, yaw_b + math.pi / 2):
        n = np.array([math.cos(yaw), math.sin(yaw)])
        if (pa @ n).max() < (pb @ n).min() or (pb @ n).max() < (pa @ n).min():
            return False
    return True


def test_the_corridor_overlap_test_agrees_with_the_corners_of_each_pair():
    rng = np.random.default_rng(3)
    centres, headings = rng.uniform(-2.0, 2.0, (40, 2)), rng.uniform(-math.pi, math.pi, 40)
    half = (0.35, 0.25)
    c_b, yaw_b, half_b = (
        rng.uniform(-2.0, 2.0, (7, 2)),
        rng.uniform(-math.pi, math.pi, 7),
        rng.uniform(0.05, 1.0, (7, 2)),
    )
    hit = _rectangles_overlap(centres, headings, half, c_b, yaw_b, half_b)
    want = np.array(
        [
            [_overlap_by_corners(c, h, half, cb, yb, hb) for cb, yb, hb in zip(c_b, yaw_b, half_b)]
            for c, h in zip(centres, headings)
        ]
    )
    assert hit.shape == (40, 7) and 0.1 < want.mean() < 0.9  # both verdicts are tested
    np.testing.assert_array_equal(hit, want)
