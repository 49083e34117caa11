"""Lidar in the blind-corner world: seed 003's low RC car, clustering, calibration, closed loop."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import DIAGRAMS
from lidar_scenes import first_scan, lidar_rig
from lbdrake.builder import build
from lbdrake.calibration.lidar_calibration import calibrate_lidar_pair
from lbdrake.perception.obstacle_detector import ObstacleDetector, ObstacleDetectorConfig
from lbdrake.scenario import load_scenario
from lbdrake.sensors.lidar import LidarConfig, MountConfig
from lbdrake.sim.runner import simulate

FILE = DIAGRAMS / "blind_corner.yaml"
LOWEST = math.radians(15.0)


def _points_on_rc_car(foam: bool, gap_m: float):
    """Lidar returns on the RC car parked across the rover's path, its near side gap_m ahead of
    the lidar (horizontally); returns (points, geometric limit)."""
    s = load_scenario(FILE, "condition_1", ["ego.cruise_speed_mps: 0.0", "agents[0].speed_mps: 0.0",
                                            f"agents[0].foam_block: {str(foam).lower()}"])
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, [-3.0, 0.0], 0.0)
    x_lidar = -3.0 + s.ego.lidars[0].mount.xyz[0]
    built.agents[0].joint.set_pose(pc, [x_lidar + gap_m + 0.1, 0.0], -math.pi / 2)   # 0.2 m wide
    sim.AdvanceTo(0.11)
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    p = scan.points_world()
    on = (np.abs(p[:, 0] - (x_lidar + gap_m + 0.1)) < 0.15) & (np.abs(p[:, 1]) < 0.3) & (p[:, 2] > 0.01)
    top = 0.35 if foam else 0.15
    limit = (s.ego.lidars[0].mount.xyz[2] - top) / math.tan(LOWEST)
    return p[on], limit


def test_low_rc_car_vanishes_under_the_lowest_beam_closer_than_the_geometric_limit():
    # Seed 003 §2.1.2: from the 0.586 m mount the -15 deg beam reaches the 0.15 m roof at ~1.63 m.
    pts_far, limit = _points_on_rc_car(foam=False, gap_m=2.5)
    assert limit == pytest.approx((0.586 - 0.15) / math.tan(LOWEST), abs=1e-6)
    assert len(pts_far) > 10
    pts_near, _ = _points_on_rc_car(foam=False, gap_m=limit - 0.25)     # far side inside the limit
    assert len(pts_near) == 0
    # With the foam block (top 0.35 m) the same spot is seen.
    pts_foam, limit_foam = _points_on_rc_car(foam=True, gap_m=limit - 0.25)
    assert limit_foam < limit - 0.25 and len(pts_foam) > 10


def test_detector_finds_separated_boxes_with_centroids_within_5_cm():
    centres = [(4.0, 4.0), (-4.0, 5.0), (5.0, -3.0), (-3.0, -4.0)]
    shapes = [(f"box{i}", Box(0.6, 0.6, 1.2), RigidTransform([x, y, 0.6])) for i, (x, y) in enumerate(centres)]
    cfg = LidarConfig(mount=MountConfig(xyz=[0, 0, 0.8], rpy_deg=[0, 0, 0]))
    sim, lidar, _ = lidar_rig(cfg, shapes, ground=True)
    scan = first_scan(sim, lidar)
    det = ObstacleDetector(ObstacleDetectorConfig(processing_latency_s=0.0), lidar.X_BS, rate_hz=10.0)
    ctx = det.CreateDefaultContext()
    det.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    det.GetInputPort("ego_state").FixValue(ctx, [0, 0, 0, 0, 0, 0])
    det.ExecuteForcedEvents(ctx)
    obstacles = list(det.GetOutputPort("obstacles").Eval(ctx))
    assert len(obstacles) == len(centres)
    for c in centres:
        d = min(math.dist(o.p_W, c) for o in obstacles)
        assert d < 0.05
    for o in obstacles:
        assert o.half_extents == pytest.approx((0.3, 0.3), abs=0.05) and not o.static


def test_detector_ground_removal_by_ransac_gives_the_same_boxes():
    shapes = [("box", Box(0.6, 0.6, 1.2), RigidTransform([4.0, 4.0, 0.6]))]
    cfg = LidarConfig(mount=MountConfig(xyz=[0, 0, 0.8], rpy_deg=[0, 0, 0]))
    sim, lidar, _ = lidar_rig(cfg, shapes, ground=True)
    scan = first_scan(sim, lidar)
    det = ObstacleDetector(ObstacleDetectorConfig(ground_removal="ransac", processing_latency_s=0.0),
                           lidar.X_BS, rate_hz=10.0)
    ctx = det.CreateDefaultContext()
    det.GetInputPort("scan").FixValue(ctx, AbstractValue.Make(scan))
    det.GetInputPort("ego_state").FixValue(ctx, [0, 0, 0, 0, 0, 0])
    det.ExecuteForcedEvents(ctx)
    obstacles = list(det.GetOutputPort("obstacles").Eval(ctx))
    assert len(obstacles) == 1 and math.dist(obstacles[0].p_W, (4.0, 4.0)) < 0.05


def test_calibration_recovers_the_mount_transform():
    # Seed 001 §4.3: a Pandar40 high at the back, a Pandar20B low at the front, NDT from a
    # tape-measure guess with no rotation.
    s = load_scenario(FILE, "condition_1", [
        "ego.cruise_speed_mps: 0.0", "ego.start_s_m: 2.0", "agents: []",
        "ego.lidars: [{name: p40, preset: Pandar40, mount: {xyz: [-0.2, 0.0, 0.8]}}, "
        "{name: p20, preset: Pandar20B, mount: {xyz: [0.3, 0.05, 0.35], rpy_deg: [0.5, 2.0, 1.5]}}]"])
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    sim.AdvanceTo(0.06)
    p40, p20 = (l.GetOutputPort("scan").Eval(l.GetMyContextFromRoot(ctx)) for l in built.lidars)
    X_true = built.lidars[0].X_BS.inverse() @ built.lidars[1].X_BS
    result = calibrate_lidar_pair(p20.xyz, p40.xyz, RigidTransform([0.5, 0.0, -0.5]))
    err = X_true.inverse() @ result.X_TS
    assert np.linalg.norm(err.translation()) < 0.02
    assert math.degrees(err.rotation().ToAngleAxis().angle()) < 0.2


@pytest.mark.parametrize("stereo", ["false", "true"])
def test_sensor_loop_condition_3_onboard_collides(stereo):
    # Lidar alone and lidar + stereo: neither sees around the corner in time.
    o = simulate(load_scenario(FILE, "condition_3", ["perception_source: sensors", "policy: onboard",
                                                     f"ego.stereo.enabled: {stereo}"])).outcome
    assert o.collision and o.collision_with == "rc_car"


def test_sensor_loop_condition_1_lidar_only_stops_at_the_far_wall():
    o = simulate(load_scenario(FILE, "condition_1", ["perception_source: sensors", "ego.stereo.enabled: false"])).outcome
    assert not o.collision and o.stopped and o.brake_cause == "far_wall"
    assert o.stop_gap_m == pytest.approx(0.6, abs=0.15)
