"""Oracle perception through its ports: walls occlude, range, the lidar's beams and its horizontal
field of view apply, the pole camera sees the hidden arm."""

import math

import pytest

from lbdrake.builder import build
from lbdrake.scenario import Scenario
from lbdrake.sensors.lidar import LidarConfig, MountConfig
from lbdrake.sensors.lidar_presets import PRESETS


def _perceive(
    policy="onboard",
    ego_xy=(-3.0, 0.0),
    rc_xy=(1.75, 4.0),
    rc_yaw=-math.pi / 2,
    foam=True,
    ego_yaw=0.0,
    lidar=None,
    stereo=False,
):
    s = Scenario(policy=policy)
    s.oracle.model_stereo = stereo
    s.agents[0].foam_block = foam
    if lidar is not None:
        s.ego.lidars[0] = lidar
    built = build(s)
    ctx = built.diagram.CreateDefaultContext()
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, list(ego_xy), ego_yaw)
    built.agents[0].joint.set_pose(pc, list(rc_xy), rc_yaw)
    oracle = built.perception
    octx = oracle.GetMyMutableContextFromRoot(ctx)
    oracle.ExecuteForcedEvents(octx)  # one capture on every channel, now
    # Deliver it: evaluate after the largest latency.
    ctx.SetTime(ctx.get_time() + 1.0)
    # The onboard channel and the camera channel (which the V2I link carries on).
    obstacles = list(oracle.GetOutputPort("obstacles").Eval(octx))
    obstacles += list(oracle.GetOutputPort("camera_obstacles").Eval(octx))
    observable = oracle.GetOutputPort("observable").Eval(octx)
    return {(o.name, o.source): o for o in obstacles}, observable


def test_body_behind_the_corner_wall_is_not_reported():
    seen, observable = _perceive(rc_xy=(1.75, 4.0))
    assert ("rc_car", "lidar") not in seen
    assert observable[0] == 0.0


def test_body_in_the_open_is_reported_with_its_true_pose_and_velocity():
    seen, observable = _perceive(ego_xy=(-1.0, 0.0), rc_xy=(1.75, 0.0))
    ob = seen[("rc_car", "lidar")]
    assert ob.p_W == pytest.approx((1.75, 0.0), abs=0.03)
    assert ob.yaw == pytest.approx(-math.pi / 2, abs=1e-6)
    assert ob.half_extents == pytest.approx((0.225, 0.1), abs=0.01)
    assert ob.static is False
    assert observable[0] == 1.0


def test_far_wall_is_a_static_obstacle_in_view():
    seen, _ = _perceive(rc_xy=(1.75, 4.0))
    wall = seen[("far_wall", "lidar")]
    assert wall.static and wall.p_W[0] == pytest.approx(6.15, abs=0.01)
    # The wall along the hidden arm of the cross road is behind the corner wall.
    assert ("inside_corner_wall_along_cross_road", "lidar") not in seen


def test_low_rc_car_without_foam_is_below_the_lidar_rings():
    # Seed 003 §2.1.2: in plain view, the 0.15 m car gives the detector too few rings (the lidar
    # rule alone).
    seen, _ = _perceive(rc_xy=(-1.0, 0.0), rc_yaw=-math.pi / 2, foam=False)
    assert ("rc_car", "lidar") not in seen
    # The same car with the foam block is detected.
    seen, _ = _perceive(rc_xy=(-1.0, 0.0), rc_yaw=-math.pi / 2, foam=True)
    assert ("rc_car", "lidar") in seen


def test_the_stereo_camera_sees_the_low_car_inside_its_frustum_and_depth_range():
    # The rover's stereo camera (87 x 58 deg, 0.5-8 m depth) has the bare car 2 m ahead, which
    # the lidar alone misses; 0.3 m ahead (inside its 0.5 m minimum depth) it does not, nor
    # beside the rover (outside the frustum: 2 m to the side at 0.5 m ahead is 76 deg off axis).
    ahead, _ = _perceive(rc_xy=(-1.0, 0.0), rc_yaw=-math.pi / 2, foam=False, stereo=True)
    assert ("rc_car", "lidar") in ahead
    # The left camera sits 0.28 m ahead of the rover's centre (-3 m): the car across the path
    # at -2.45 m spans -2.55..-2.35 m, depths 0.17-0.37 m.
    too_near, _ = _perceive(rc_xy=(-2.45, 0.0), rc_yaw=-math.pi / 2, foam=False, stereo=True)
    assert ("rc_car", "lidar") not in too_near
    beside, _ = _perceive(rc_xy=(-2.5, -2.0), rc_yaw=0.0, foam=False, stereo=True)
    assert ("rc_car", "lidar") not in beside


# A Livox HAP (120 deg) on a mount yawed 20 deg left, its sector centred 10 deg further left, on a
# rover heading 30 deg: in the world the sector spans 30 + 20 + 10 -+ 60 = 0 .. 120 deg.
HAP_MOUNT_YAW_DEG, HAP_CENTER_DEG, EGO_YAW_DEG = 20.0, 10.0, 30.0
HAP_HALF_DEG = PRESETS["Livox-HAP"].horizontal_fov_deg / 2
HAP_EDGES_DEG = {
    "left": EGO_YAW_DEG + HAP_MOUNT_YAW_DEG + HAP_CENTER_DEG + HAP_HALF_DEG,
    "right": EGO_YAW_DEG + HAP_MOUNT_YAW_DEG + HAP_CENTER_DEG - HAP_HALF_DEG,
}
EGO_XY, MOUNT_Z = (2.0, -3.0), 0.586  # the open junction; the lidar sits above the rover's origin
RC_HALF_LENGTH, RC_HALF_WIDTH = 0.225, 0.1  # models/rc_car.sdf chassis (the foam block is narrower)


@pytest.mark.parametrize("edge", ["left", "right"])
@pytest.mark.parametrize("inside", [True, False])
def test_lidar_sees_only_inside_its_horizontal_field_of_view(edge, inside):
    # The RC car (with its foam block, so that rings are no limit) 2.5 m from the lidar, its
    # length along the line of sight: its corners are atan(w / (r - l)) either side of its
    # centre's azimuth. Centred that much plus 1 deg inside the edge it is wholly inside, that
    # much plus 1 deg outside wholly outside.
    r, margin = 2.5, math.radians(1.0)
    spread = math.atan(RC_HALF_WIDTH / (r - RC_HALF_LENGTH))
    toward_inside = -1.0 if edge == "left" else 1.0
    alpha = math.radians(HAP_EDGES_DEG[edge]) + toward_inside * (spread + margin) * (1.0 if inside else -1.0)
    rc_xy = (EGO_XY[0] + r * math.cos(alpha), EGO_XY[1] + r * math.sin(alpha))
    lidar = LidarConfig(
        preset="Livox-HAP",
        fov_center_deg=HAP_CENTER_DEG,
        mount=MountConfig(xyz=[0.0, 0.0, MOUNT_Z], rpy_deg=[0.0, 0.0, HAP_MOUNT_YAW_DEG]),
    )
    seen, observable = _perceive(
        ego_xy=EGO_XY, ego_yaw=math.radians(EGO_YAW_DEG), rc_xy=rc_xy, rc_yaw=alpha, lidar=lidar
    )
    assert (("rc_car", "lidar") in seen) == inside
    assert observable[0] == (1.0 if inside else 0.0)


def test_a_spinning_lidar_sees_all_around():
    # The VLP-16 (360 deg) sees the same car where the HAP could not, behind its sector's left edge.
    alpha = math.radians(HAP_EDGES_DEG["left"] + 10.0)
    rc_xy = (EGO_XY[0] + 2.5 * math.cos(alpha), EGO_XY[1] + 2.5 * math.sin(alpha))
    seen, observable = _perceive(ego_xy=EGO_XY, ego_yaw=math.radians(EGO_YAW_DEG), rc_xy=rc_xy, rc_yaw=alpha)
    assert ("rc_car", "lidar") in seen and observable[0] == 1.0


def test_pole_camera_sees_the_hidden_arm_when_connected():
    seen, observable = _perceive(policy="connected", rc_xy=(1.75, 4.0), foam=False)
    assert ("rc_car", "lidar") not in seen
    assert ("rc_car", "camera") in seen
    assert observable[0] == 1.0


def test_delivery_waits_for_the_latency():
    s = Scenario(policy="connected")
    built = build(s)
    ctx = built.diagram.CreateDefaultContext()
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.agents[0].joint.set_pose(pc, [1.75, 4.0], -math.pi / 2)
    oracle = built.perception
    octx = oracle.GetMyMutableContextFromRoot(ctx)
    oracle.ExecuteForcedEvents(octx)
    # The camera channel leaves the oracle after the processing time (the link adds its own).
    latency = s.oracle.camera_processing_s
    ctx.SetTime(latency - 0.01)
    assert not list(oracle.GetOutputPort("camera_obstacles").Eval(octx))
    ctx.SetTime(latency + 0.01)
    cams = list(oracle.GetOutputPort("camera_obstacles").Eval(octx))
    assert [o.name for o in cams] == ["rc_car"] and cams[0].stamp == 0.0 and cams[0].source == "camera"
    assert not [o for o in oracle.GetOutputPort("obstacles").Eval(octx) if o.source == "camera"]
