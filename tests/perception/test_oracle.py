"""Oracle perception through its ports: walls occlude, range and the lidar's beams apply, the
pole camera sees the hidden arm."""

import math

import pytest

from lbdrake.builder import build
from lbdrake.scenario import Scenario


def _perceive(policy="onboard", ego_xy=(-3.0, 0.0), rc_xy=(1.75, 4.0), rc_yaw=-math.pi / 2, foam=True):
    s = Scenario(policy=policy)
    s.agents[0].foam_block = foam
    built = build(s)
    ctx = built.diagram.CreateDefaultContext()
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, list(ego_xy), 0.0)
    built.agents[0].joint.set_pose(pc, list(rc_xy), rc_yaw)
    oracle = built.perception
    octx = oracle.GetMyMutableContextFromRoot(ctx)
    oracle.ExecuteForcedEvents(octx)              # one capture on every channel, now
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
    # Seed 003 §2.1.2: in plain view, the 0.15 m car gives the detector too few rings.
    seen, _ = _perceive(rc_xy=(-1.0, 0.0), rc_yaw=-math.pi / 2, foam=False)
    assert ("rc_car", "lidar") not in seen
    # The same car with the foam block is detected.
    seen, _ = _perceive(rc_xy=(-1.0, 0.0), rc_yaw=-math.pi / 2, foam=True)
    assert ("rc_car", "lidar") in seen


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
