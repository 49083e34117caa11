"""The occlusion monitor through its ports: the lidar's ring-count rule, static-only blocking, the
visible length past a wall corner and the camera frustum, each against a hand computation."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, FramePoseVector, GeometryFrame, GeometryInstance, PerceptionProperties, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from lbdrake.geometry.scene_raycaster import SceneRaycaster
from lbdrake.perception.occlusion_monitor import ApproachConfig, CameraCoverage, LidarCoverage, OcclusionMonitor
from lbdrake.sensors.lidar_presets import PRESETS

SPACING = 0.05                 # lane sample spacing (m): every expectation below is good to one sample
VLP16_DEG = np.asarray(PRESETS["VLP-16"].elevations_deg, float)
MOUNT_Z = 0.586                # the rover's lidar mount height (models/rover.sdf)
GROUND_CUT = 0.1               # ObstacleDetectorConfig.ground_clearance_m
FAR = RigidTransform([0.0, 0.0, -1e3])
# A box far behind the sensor, so that the static scene is never empty.
ANCHOR = ("anchor", Box(0.1, 0.1, 0.1), RigidTransform([-80.0, 0.0, 0.0]))


def _monitor(coverages, approaches, static_shapes=(), moving_shapes=()):
    """A SceneGraph with anchored ``static_shapes`` and ``moving_shapes`` (name, Shape, X_WG) each on
    a frame of its own posed at X_WG, the rover frame at the world origin, and an OcclusionMonitor
    on it. Returns the monitor's visible lengths after one forced update."""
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
    monitor = builder.AddSystem(OcclusionMonitor(approaches, raycaster, ego, coverages, spacing_m=SPACING))
    builder.Connect(sg.get_query_output_port(), monitor.GetInputPort("query"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    mctx = monitor.GetMyMutableContextFromRoot(ctx)
    monitor.ExecuteForcedEvents(mctx)
    return np.asarray(monitor.GetOutputPort("visible_length").Eval(mctx))


def _lidar(elevations_deg, min_rings, z=MOUNT_Z, max_range=100.0):
    return LidarCoverage(RigidTransform([0.0, 0.0, z]), np.radians(elevations_deg), GROUND_CUT, min_rings, max_range)


def _radial(x0, x1=20.0, height=0.15):
    """A lane straight ahead of the sensor along +x, from x0 outwards."""
    return ApproachConfig(name=f"radial_{x0}", lane=[[x0, 0.0], [x1, 0.0]], height_m=height)


def _rings_crossing(d, top, z=MOUNT_Z, elevations_deg=VLP16_DEG):
    """By hand, beam by beam: beam e is at height z + d tan(e) at horizontal distance d; it
    crosses a phantom of height ``top`` when that lies between the ground cut and the top."""
    count = 0
    for e in np.radians(elevations_deg):
        if e < 0:       # falling beam: above the top until (z - top)/tan|e|, below the cut after (z - cut)/tan|e|
            lo, hi = (z - top) / math.tan(-e), (z - GROUND_CUT) / math.tan(-e)
        elif e > 0:     # rising beam: above the cut from the start, above the top after (top - z)/tan e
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
    start = 0.5 * (lo_15 + hi_15)           # mid-interval of the lowest beam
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


# A crossing lane 3 m ahead, going left from the rover's path, and the corner of a wall between:
# the wall fills x in [-5, 2], y in [1.12, 1.42] (2 m tall), its corner nearest the lane at (2, 1.12).
LANE_X, CORNER = 3.0, (2.0, 1.12)
CROSSING = ApproachConfig(name="crossing", lane=[[LANE_X, 0.0], [LANE_X, 8.0]], height_m=1.0)
WALL = ("wall", Box(7.0, 0.3, 2.0), RigidTransform([-1.5, 1.27, 1.0]))
SEES_EVERYWHERE = [_lidar([0.0], 1, z=0.5)]    # a level beam at 0.5 m crosses the 1 m phantom anywhere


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
