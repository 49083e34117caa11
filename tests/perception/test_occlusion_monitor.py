"""The occlusion monitor through its ports: the lidar's ring-count rule and horizontal field of
view, static-only blocking (also behind a moving body), the visible length past a wall corner and
the camera frustum, each against a hand computation."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, FramePoseVector, GeometryFrame, GeometryInstance, PerceptionProperties, SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.messages import LidarScan
from lbdrake.perception.occlusion_monitor import (
    SILENT_AFTER_PERIODS,
    ApproachConfig,
    CameraCoverage,
    LidarCoverage,
    OcclusionMonitor,
    SensorHeartbeat,
)
from lbdrake.sensors.lidar_presets import PRESETS

SPACING = 0.05  # lane sample spacing (m): every expectation below is good to one sample
VLP16_DEG = np.asarray(PRESETS["VLP-16"].elevations_deg, float)
MOUNT_Z = 0.586  # the rover's lidar mount height (models/rover.sdf)
GROUND_CUT = 0.1  # ObstacleDetectorConfig.ground_clearance_m
FAR = RigidTransform([0.0, 0.0, -1e3])
# A box far behind the sensor, so that the static scene is never empty.
ANCHOR = ("anchor", Box(0.1, 0.1, 0.1), RigidTransform([-80.0, 0.0, 0.0]))


def _monitor(coverages, approaches, static_shapes=(), moving_shapes=(), heartbeats=None, data=None, t=0.0):
    """A SceneGraph with anchored ``static_shapes`` and ``moving_shapes`` (name, Shape, X_WG) each on
    a frame of its own posed at X_WG, the rover frame at the world origin, and an OcclusionMonitor
    on it. Returns the monitor's visible lengths after one forced update at time ``t``, with
    ``data`` ({name: LidarScan}) fixed on its heartbeat inputs."""
    builder = DiagramBuilder()
    sg = builder.AddSystem(SceneGraph())
    src = sg.RegisterSource("occlusion_test")
    for name, shape, X_WG in [ANCHOR, *static_shapes]:
        gid = sg.RegisterAnchoredGeometry(src, GeometryInstance(X_WG, shape, name))
        sg.AssignRole(src, gid, PerceptionProperties())
    ego = sg.RegisterFrame(src, GeometryFrame("rover"))
    poses = FramePoseVector()
    poses.set_value(ego, RigidTransform())
    for name, shape, X_WG in moving_shapes:
        frame = sg.RegisterFrame(src, GeometryFrame(f"{name}_frame"))
        gid = sg.RegisterGeometry(src, frame, GeometryInstance(RigidTransform(), shape, name))
        sg.AssignRole(src, gid, PerceptionProperties())
        poses.set_value(frame, X_WG)
    pose_source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(poses)))
    builder.Connect(pose_source.get_output_port(), sg.get_source_pose_port(src))
    raycaster = SceneRaycaster(sg.model_inspector(), static_poses={}, exclude_frames=[ego])
    assert len(raycaster.dynamic_frames) == len(moving_shapes)
    monitor = builder.AddSystem(
        OcclusionMonitor(approaches, raycaster, ego, coverages, spacing_m=SPACING, heartbeats=heartbeats)
    )
    builder.Connect(sg.get_query_output_port(), monitor.GetInputPort("query"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    ctx.SetTime(t)
    mctx = monitor.GetMyMutableContextFromRoot(ctx)
    for name, scan in (data or {}).items():
        monitor.GetInputPort(f"data_{name}").FixValue(mctx, scan)
    monitor.ExecuteForcedEvents(mctx)
    _monitor.silent = np.asarray(monitor.GetOutputPort("silent_sensors").Eval(mctx))
    _monitor.per_channel = np.asarray(monitor.GetOutputPort("channel_visible_length").Eval(mctx))
    return np.asarray(monitor.GetOutputPort("visible_length").Eval(mctx))


def _lidar(
    elevations_deg,
    min_rings,
    z=MOUNT_Z,
    max_range=100.0,
    hfov_deg=360.0,
    fov_center_deg=0.0,
    mount_yaw_deg=0.0,
    mount_pitch_deg=0.0,
    min_range=0.0,
):
    R_BS = RotationMatrix(RollPitchYaw(0.0, math.radians(mount_pitch_deg), math.radians(mount_yaw_deg)))
    X_BS = RigidTransform(R_BS, [0.0, 0.0, z])
    return LidarCoverage(
        X_BS,
        np.radians(elevations_deg),
        GROUND_CUT,
        min_rings,
        max_range,
        horizontal_fov_rad=math.radians(hfov_deg),
        fov_center_rad=math.radians(fov_center_deg),
        min_range_m=min_range,
    )


def _radial(x0, x1=20.0, height=0.15):
    """A lane straight ahead of the sensor along +x, from x0 outwards."""
    return ApproachConfig(name=f"radial_{x0}", lane=[[x0, 0.0], [x1, 0.0]], height_m=height)


def _rings_crossing(d, top, z=MOUNT_Z, elevations_deg=VLP16_DEG):
    """By hand, beam by beam: beam e is at height z + d tan(e) at horizontal distance d; it
    crosses a phantom of height ``top`` when that lies between the ground cut and the top."""
    count = 0
    for e in np.radians(elevations_deg):
        if e < 0:  # falling beam: above the top until (z - top)/tan|e|, below the cut after (z - cut)/tan|e|
            lo, hi = (z - top) / math.tan(-e), (z - GROUND_CUT) / math.tan(-e)
        elif e > 0:  # rising beam: above the cut from the start, above the top after (top - z)/tan e
            lo, hi = (GROUND_CUT - z) / math.tan(e), (top - z) / math.tan(e)
        else:
            lo, hi = (-math.inf, math.inf) if GROUND_CUT <= z <= top else (math.inf, -math.inf)
        count += lo <= d <= hi
    return count


def test_a_vlp16_never_puts_three_rings_on_the_rc_car():
    # The falling beams' intervals [(z - 0.15)/tan|e|, (z - 0.1)/tan|e|] are disjoint (their length
    # ratio 0.486/0.436 = 1.11 is below tan(|e| + 2 deg)/tan|e| >= 1.16 for every VLP-16 beam): at
    # most one ring lands on the 0.15 m car anywhere, so the lidar vouches for no point with the
    # default min_rings = 3, and for the -15 deg beam's interval with min_rings = 1.
    d = np.arange(0.5, 30.0, 0.01)
    assert max(_rings_crossing(x, 0.15) for x in d) == 1
    lo_15, hi_15 = (MOUNT_Z - 0.15) / math.tan(math.radians(15)), (MOUNT_Z - GROUND_CUT) / math.tan(math.radians(15))
    start = 0.5 * (lo_15 + hi_15)  # mid-interval of the lowest beam
    none, one = _monitor([_lidar(VLP16_DEG, 3)], [_radial(start)]), _monitor([_lidar(VLP16_DEG, 1)], [_radial(start)])
    assert none[0] == 0.0
    # The first sample past hi_15 is the first the lidar cannot vouch for.
    assert hi_15 - start < one[0] <= hi_15 - start + SPACING


def test_the_lidar_vouches_while_min_rings_beams_cross_a_taller_phantom():
    # A 0.7 m phantom: the -1, -3 and +1 deg beams cross it out to (0.7 - z)/tan(1 deg) = 6.53 m
    # (where the +1 deg beam passes over its top); beyond, only two rings until 9.27 m.
    top, x0 = 0.7, 1.0
    d_star = (top - MOUNT_Z) / math.tan(math.radians(1.0))
    assert _rings_crossing(d_star - 1e-6, top) == 3 and _rings_crossing(d_star + 1e-6, top) == 2
    assert min(_rings_crossing(x, top) for x in np.arange(x0, d_star, 0.01)) >= 3
    visible = _monitor([_lidar(VLP16_DEG, 3)], [_radial(x0, height=top)])
    assert d_star - x0 < visible[0] <= d_star - x0 + SPACING
    # With four rings required it ends where the -5 deg beam drops under the cut: 0.486/tan(5 deg).
    d4 = (MOUNT_Z - GROUND_CUT) / math.tan(math.radians(5.0))
    assert _rings_crossing(d4 - 1e-6, top) == 4 and _rings_crossing(d4 + 1e-6, top) == 3
    visible4 = _monitor([_lidar(VLP16_DEG, 4)], [_radial(x0, height=top)])
    assert d4 - x0 < visible4[0] <= d4 - x0 + SPACING


def test_the_lidar_vouches_only_within_its_range():
    # A level beam at mount height crosses a 1 m phantom at any distance: only the range limits it.
    visible = _monitor([_lidar([0.0], 1, z=0.5, max_range=7.0)], [_radial(1.0, height=1.0)])
    # Samples from x = 1 m: the first one beyond 7 m (the 6 m one may round either way).
    assert 7.0 - 1.0 - 1e-9 <= visible[0] <= 7.0 - 1.0 + SPACING + 1e-9
    # Nor inside its minimum range: with 2 m of it, the lane from 1 m out is not vouched for at
    # all, the lane from 2.5 m out to the end of the range.
    near = _monitor(
        [_lidar([0.0], 1, z=0.5, max_range=7.0, min_range=2.0)], [_radial(1.0, height=1.0), _radial(2.5, height=1.0)]
    )
    assert near[0] == 0.0
    assert 7.0 - 2.5 - 1e-9 <= near[1] <= 7.0 - 2.5 + SPACING + 1e-9


def test_a_pitched_lidar_counts_its_beams_in_its_own_frame():
    # A single level beam on a mount pitched 5 deg nose down points 5 deg below the horizon: it
    # crosses a 1 m phantom above the ground cut out to (z - cut) / tan(5 deg) = 4.57 m only.
    z, pitch = 0.5, 5.0
    d_cut = (z - GROUND_CUT) / math.tan(math.radians(pitch))
    visible = _monitor([_lidar([0.0], 1, z=z, mount_pitch_deg=pitch)], [_radial(1.0, height=1.0)])
    assert d_cut - 1.0 < visible[0] <= d_cut - 1.0 + SPACING
    # Level, the same beam crosses it all along the lane.
    assert _monitor([_lidar([0.0], 1, z=z)], [_radial(1.0, height=1.0)])[0] == pytest.approx(19.0)


# A crossing lane 3 m ahead, going left from the rover's path, and the corner of a wall between:
# the wall fills x in [-5, 2], y in [1.12, 1.42] (2 m tall), its corner nearest the lane at (2, 1.12).
LANE_X, CORNER = 3.0, (2.0, 1.12)
CROSSING = ApproachConfig(name="crossing", lane=[[LANE_X, 0.0], [LANE_X, 8.0]], height_m=1.0)
WALL = ("wall", Box(7.0, 0.3, 2.0), RigidTransform([-1.5, 1.27, 1.0]))
SEES_EVERYWHERE = [_lidar([0.0], 1, z=0.5)]  # a level beam at 0.5 m crosses the 1 m phantom anywhere


def test_open_lane_is_visible_to_its_end():
    assert _monitor(SEES_EVERYWHERE, [CROSSING])[0] == pytest.approx(8.0)


def test_visible_length_ends_on_the_sight_line_past_the_wall_corner():
    # The sight line from the sensor (the origin) past the corner reaches the lane at
    # y = LANE_X * corner_y / corner_x = 1.68 m; every lane point further out is behind the wall.
    y_star = LANE_X * CORNER[1] / CORNER[0]
    visible = _monitor(SEES_EVERYWHERE, [CROSSING], static_shapes=[WALL])
    assert y_star < visible[0] <= y_star + SPACING


def test_a_moving_body_does_not_hide_the_lane_a_static_wall_does():
    # The same box as a moving body: the monitor assumes a body in the way would be seen itself,
    # so only the static scene cuts the visible length.
    visible = _monitor(SEES_EVERYWHERE, [CROSSING], moving_shapes=[WALL])
    assert visible[0] == pytest.approx(8.0)
    # A static wall beside a moving body still cuts it.
    parked = ("parked", Box(0.4, 0.4, 2.0), RigidTransform([1.5, 0.5, 1.0]))
    visible = _monitor(SEES_EVERYWHERE, [CROSSING], static_shapes=[WALL], moving_shapes=[parked])
    assert LANE_X * CORNER[1] / CORNER[0] < visible[0] <= LANE_X * CORNER[1] / CORNER[0] + SPACING


def test_a_moving_body_in_front_of_the_wall_does_not_open_the_lane_behind_it():
    # A moving box just in front of the wall's near face (x in [0.3, 1.9], y in [0.8, 1.1]): the
    # sight lines to every lane point beyond the corner's sight line first hit the box, then the
    # wall. The wall still hides them: the visible length is the wall-alone one, 1.68 m.
    y_star = LANE_X * CORNER[1] / CORNER[0]
    box = ("cart", Box(1.6, 0.3, 2.0), RigidTransform([1.1, 0.95, 1.0]))
    # By hand: the ray from the origin to (LANE_X, y) crosses the box's near face y = 0.8 at
    # x = 0.8 LANE_X / y, inside [0.3, 1.9] for every y from y_star to the lane's end (8 m).
    assert 0.3 <= 0.8 * LANE_X / 8.0 and 0.8 * LANE_X / y_star <= 1.9
    visible = _monitor(SEES_EVERYWHERE, [CROSSING], static_shapes=[WALL], moving_shapes=[box])
    assert y_star < visible[0] <= y_star + SPACING


def test_the_lidar_vouches_only_inside_its_horizontal_field_of_view():
    # A Livox-HAP-like 120 degree lidar, mounted yawed 15 deg left, its sector centred on the
    # sensor's x axis: in the rover frame it covers azimuths -45 .. 75 deg.
    mount_yaw, half = 15.0, 60.0
    left, right = math.radians(mount_yaw + half), math.radians(mount_yaw - half)
    cov = _lidar([0.0], 1, z=0.5, hfov_deg=2 * half, mount_yaw_deg=mount_yaw)
    # A lane 3 m to the left going from ahead (x = 3) to behind (x = -3): it leaves the sector
    # where y / x = tan(75 deg), at x = 3 / tan(75 deg) = 0.80 m, 2.20 m along it.
    across = ApproachConfig(name="across", lane=[[3.0, 3.0], [-3.0, 3.0]], height_m=1.0)
    # A lane 3 m ahead going right: it leaves the sector at y = -3 tan(45 deg) = -3 m, 4 m along it.
    ahead = ApproachConfig(name="ahead", lane=[[3.0, 1.0], [3.0, -8.0]], height_m=1.0)
    visible = _monitor([cov], [across, ahead])
    s_left = 3.0 - 3.0 / math.tan(left)
    s_right = 1.0 - 3.0 * math.tan(right)
    assert s_left < visible[0] <= s_left + SPACING
    assert s_right < visible[1] <= s_right + SPACING + 1e-9  # the 4 m sample lies on the edge
    # Just inside / just outside the left edge, 1 degree either side: a short radial lane from
    # 3 to 3.5 m out along that azimuth is seen whole, or not at all.
    for angle, seen in ((left - math.radians(1.0), 0.5), (left + math.radians(1.0), 0.0)):
        u = np.array([math.cos(angle), math.sin(angle)])
        radial = ApproachConfig(name="radial", lane=[list(3.0 * u), list(3.5 * u)], height_m=1.0)
        assert _monitor([cov], [radial])[0] == pytest.approx(seen)
    # The same lidar as a 360 degree unit vouches for both lanes to their ends.
    full = _monitor([_lidar([0.0], 1, z=0.5, mount_yaw_deg=mount_yaw)], [across, ahead])
    assert full == pytest.approx([6.0, 9.0])


def test_a_rear_facing_sector_wraps_around_180_degrees():
    # A 90 degree sector centred behind the sensor (fov_center 180 deg): it covers |azimuth| >= 135.
    cov = _lidar([0.0], 1, z=0.5, hfov_deg=90.0, fov_center_deg=180.0)
    behind = ApproachConfig(name="behind", lane=[[-3.0, 0.0], [-3.0, 8.0]], height_m=1.0)
    ahead = ApproachConfig(name="ahead", lane=[[3.0, 0.0], [3.0, 8.0]], height_m=1.0)
    visible = _monitor([cov], [behind, ahead])
    # Behind: it leaves the sector at y = 3 tan(45 deg) = 3 m. Ahead: never inside.
    # (The sample at 3 m lies on the edge, which counts as inside.)
    assert 3.0 < visible[0] <= 3.0 + SPACING + 1e-9
    assert visible[1] == 0.0


# A forward camera at 0.5 m looking along the rover's x axis (camera frame: x right, y down, z forward).
HFOV, VFOV, MAX_DEPTH = math.radians(87.0), math.radians(58.0), 6.0
R_BC = RotationMatrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
CAMERA = CameraCoverage(RigidTransform(R_BC, [0.0, 0.0, 0.5]), math.tan(HFOV / 2), math.tan(VFOV / 2), MAX_DEPTH)


def test_camera_vouches_only_inside_its_horizontal_fov_and_depth_range():
    crossing = ApproachConfig(name="crossing", lane=[[LANE_X, 0.0], [LANE_X, 8.0]], height_m=0.15)
    radial = _radial(1.0, 12.0)
    visible = _monitor([CAMERA], [crossing, radial])
    # The crossing lane leaves the field of view where y / LANE_X = tan(hfov / 2).
    y_fov = LANE_X * math.tan(HFOV / 2)
    assert y_fov < visible[0] <= y_fov + SPACING
    # The lane straight ahead leaves the depth range at x = MAX_DEPTH (depth = x there).
    assert MAX_DEPTH - 1.0 - 1e-9 <= visible[1] <= MAX_DEPTH - 1.0 + SPACING + 1e-9
    # The phantom's centre (0.075 m) is within the vertical field of view all along both lanes.
    assert (0.5 - 0.075) / 1.0 < math.tan(VFOV / 2)


def test_camera_and_lidar_coverages_add_up():
    # The lidar sees the crossing lane to its end, the camera only within its field of view: a
    # point counts when any sensor vouches for it.
    visible = _monitor([CAMERA, *SEES_EVERYWHERE], [CROSSING])
    assert visible[0] == pytest.approx(8.0)


def test_a_silent_sensor_vouches_for_nothing_until_it_speaks_again():
    # The 1 m phantom of the range test: 6 m of lane vouched for while the lidar's newest scan is
    # fresh; once it is older than SILENT_AFTER_PERIODS scan periods (a blackout or a freeze keeps
    # the old stamp) the lidar vouches for nothing, and says so.
    period = 0.1
    lidar, lane = _lidar([0.0], 1, z=0.5, max_range=7.0), [_radial(1.0, height=1.0)]
    beat = [SensorHeartbeat("lidar", period)]
    scan = dataclasses.replace(LidarScan.empty("lidar"), stamp=2.0)
    fresh_t = 2.0 + SILENT_AFTER_PERIODS * period - 1e-3
    fresh = _monitor([lidar], lane, heartbeats=beat, data={"lidar": scan}, t=fresh_t)
    assert 6.0 - 1e-9 <= fresh[0] <= 6.0 + SPACING + 1e-9 and list(_monitor.silent) == [0.0]
    silent = _monitor([lidar], lane, heartbeats=beat, data={"lidar": scan}, t=fresh_t + 2e-3)
    assert silent[0] == 0.0 and list(_monitor.silent) == [1.0]
    # The camera beside it still vouches for its own frustum: the remaining sensors' coverage.
    both = _monitor([lidar, CAMERA], lane, heartbeats=[beat[0], None], data={"lidar": scan}, t=fresh_t + 2e-3)
    assert list(_monitor.silent) == [1.0, 0.0]
    assert both[0] == _monitor([CAMERA], lane)[0] > 0.0


def test_each_sensor_vouches_for_its_own_length_and_a_silent_one_for_none():
    # The crossing lane: the lidar sees it to its end (8 m), the camera to its field of view's
    # edge; the union is the longer. Per approach then per coverage, in the coverages' order.
    camera_alone = _monitor([CAMERA], [CROSSING])[0]
    assert camera_alone == pytest.approx(LANE_X * math.tan(HFOV / 2), abs=SPACING)
    visible = _monitor([CAMERA, *SEES_EVERYWHERE], [CROSSING])
    assert list(_monitor.per_channel) == pytest.approx([camera_alone, 8.0]) and visible[0] == pytest.approx(8.0)
    # A silent lidar vouches for nothing: its entry is 0, the camera's stays.
    period = 0.1
    lidar, lane = _lidar([0.0], 1, z=0.5, max_range=7.0), [_radial(1.0, height=1.0)]
    scan = dataclasses.replace(LidarScan.empty("lidar"), stamp=2.0)
    late = 2.0 + SILENT_AFTER_PERIODS * period + 1e-3
    _monitor([lidar, CAMERA], lane, heartbeats=[SensorHeartbeat("lidar", period), None], data={"lidar": scan}, t=late)
    assert _monitor.per_channel[0] == 0.0 and _monitor.per_channel[1] == _monitor([CAMERA], lane)[0] > 0.0
