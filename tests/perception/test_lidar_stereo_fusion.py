"""Lidar-stereo fusion: injected stereo outliers rejected against the lidar, inliers kept; seed
003's low RC car one metre ahead, under the lidar's lowest beam, found through the stereo points
(and by the lidar alone once its foam block reaches the beams)."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import SCENARIOS
from lbdrake.builder import build
from lbdrake.messages import LidarScan
from lbdrake.perception.lidar_stereo_fusion import FusionConfig, fuse
from lbdrake.perception.obstacle_detector import segment
from lbdrake.scenario import load_scenario
from lbdrake.sensors.lidar import MountConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig

RIG = StereoCameraConfig(mount=MountConfig(xyz=[0.0, 0.0475, 0.0], rpy_deg=[0, 0, 0]), max_depth_m=12.0)
# models/rc_car_foam_block.sdf: a 0.3 x 0.18 x 0.2 m block centred 0.25 m above the car's
# footprint centre, its 0.18 m side along the car's width; models/rc_car.sdf: chassis top 0.15 m.
FOAM_HALF_WIDTH_M, FOAM_BOTTOM_M, FOAM_TOP_M = 0.09, 0.15, 0.35
RC_CAR_HALF_WIDTH_M = 0.1


def test_fusion_rejects_injected_outliers_and_keeps_inliers():
    cam = RIG
    # Stereo: a plane 4 m ahead on a pixel grid; 50 points pushed 1 m off.
    u, v = np.meshgrid(np.arange(100, 540, 4), np.arange(100, 380, 4))
    u, v = u.ravel(), v.ravel()
    z = np.full(u.size, 4.0)
    rng = np.random.default_rng(1)
    bad = rng.choice(u.size, 50, replace=False)
    z_meas = z + rng.normal(0, 0.01, u.size)
    z_meas[bad] += 1.0
    xyz = np.stack([(u - cam.cx) / cam.fx * z_meas, (v - cam.cy) / cam.fy * z_meas, z_meas], axis=1)
    stereo = LidarScan(
        sensor="stereo",
        stamp=0.0,
        xyz=xyz.astype(np.float32),
        intensity=np.zeros(u.size, np.float32),
        ring=(v // 16).astype(np.uint16),
        time=np.zeros(u.size, np.float32),
        range=z_meas.astype(np.float32),
    )
    # Lidar: the same plane, sparse (every 3rd stereo pixel), in a lidar frame S = camera frame.
    sel = np.arange(0, u.size, 3)
    lz = z[sel]
    lxyz = np.stack([(u[sel] - cam.cx) / cam.fx * lz, (v[sel] - cam.cy) / cam.fy * lz, lz], axis=1)
    lidar = LidarScan(
        sensor="lidar",
        stamp=0.0,
        xyz=lxyz.astype(np.float32),
        intensity=np.zeros(sel.size, np.float32),
        ring=np.zeros(sel.size, np.uint16),
        time=np.zeros(sel.size, np.float32),
        range=lz.astype(np.float32),
    )
    fused, keep = fuse(lidar, stereo, RigidTransform(), cam, FusionConfig())
    assert not keep[bad].any()  # every outlier rejected
    good = np.setdiff1d(np.arange(u.size), bad)
    assert keep[good].mean() > 0.99  # inliers kept
    assert len(fused) == len(lidar) + keep.sum()
    # The same points captured more than max_age_periods frame periods from the scan (a frozen
    # camera): none fused, either way in time; at the limit still all of them.
    limit = FusionConfig().max_age_periods / cam.rate_hz
    for age, fused_any in ((limit - 1e-6, True), (limit + 1e-6, False), (-limit - 1e-6, False)):
        _, kept = fuse(lidar, dataclasses.replace(stereo, stamp=-age), RigidTransform(), cam, FusionConfig())
        assert kept.any() == fused_any and (not fused_any or np.array_equal(kept, keep))


def _scan(sensor, xyz):
    n = len(xyz)
    return LidarScan(
        sensor=sensor,
        stamp=0.0,
        xyz=np.asarray(xyz, np.float32),
        intensity=np.zeros(n, np.float32),
        ring=np.zeros(n, np.uint16),
        time=np.zeros(n, np.float32),
        range=np.linalg.norm(np.asarray(xyz, float), axis=1).astype(np.float32),
    )


def test_where_the_lidar_sees_an_edge_a_stereo_point_at_either_surface_or_between_is_kept():
    """An image cell whose lidar returns are an edge at 2 m and the wall behind at 5 m: stereo
    points at 2 m, 3.5 m and 5 m lie in that depth span and are kept; one well in front of the
    edge or well behind the wall is not (by the gate, gate_sigma x the stereo depth sigma)."""
    cam, config = RIG, FusionConfig()
    u, v = cam.cx + 3.0, cam.cy + 3.0  # one pixel, inside one window_px cell
    ray = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])
    lidar = _scan("lidar", [2.0 * ray, 5.0 * ray])
    depths = np.array([1.0, 2.0, 3.5, 5.0, 8.0])
    sigma = depths**2 * cam.disparity_sigma_px / (cam.fx * cam.baseline_m)
    gate = np.maximum(config.gate_sigma * sigma, config.min_gate_m)
    assert 1.0 + gate[0] < 2.0 and 8.0 - gate[4] > 5.0  # the two outside the span by more than their gates
    _, keep = fuse(lidar, _scan("stereo", depths[:, None] * ray), RigidTransform(), cam, config)
    assert keep.tolist() == [False, True, True, True, False]


def test_a_stereo_point_is_vetted_by_the_lidar_depths_of_the_3_by_3_cells_around_its_own():
    """One lidar return at 3 m in the image's corner cell; stereo points at 8 m (far outside its
    gate) are rejected in that cell and in the cells next to it, just outside the image too, and
    kept (not vetted) two cells away or far outside the image."""
    cam, config = RIG, FusionConfig()
    w = config.window_px

    def ray(u, v):
        return np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0])

    lidar = _scan("lidar", [3.0 * ray(1.5, 1.5)])
    pixels = {
        "same cell": (w - 0.5, 0.5),
        "next cell across": (w + 0.5, 0.5),
        "next cell down and across": (w + 0.5, w + 0.5),
        "just left of the image": (-0.5, 0.5),
        "just above the image": (0.5, -0.5),
        "two cells across": (2 * w + 0.5, 0.5),
        "two cells down": (0.5, 2 * w + 0.5),
        "two cells left of the image": (-w - 0.5, 0.5),
        "far outside the image": (-1000.0, -1000.0),
    }
    stereo = _scan("stereo", [8.0 * ray(u, v) for u, v in pixels.values()] + [[np.nan, 0.0, 8.0]])
    _, keep = fuse(lidar, stereo, RigidTransform(), cam, config)
    kept = {name for name, k in zip([*pixels, "not finite"], keep) if k}
    assert kept == {
        "two cells across",
        "two cells down",
        "two cells left of the image",
        "far outside the image",
        "not finite",
    }
    # The opposite corner of the image: its cells' neighbours beyond the right and bottom edges.
    W, H = cam.width, cam.height
    lidar = _scan("lidar", [3.0 * ray(W - 1.5, H - 1.5)])
    stereo = _scan("stereo", [8.0 * ray(W + 0.5, H + 0.5), 8.0 * ray(W + w + 0.5 + (-W) % w, H - 1.5)])
    _, keep = fuse(lidar, stereo, RigidTransform(), cam, config)
    assert keep.tolist() == [False, True]


def _rings_on_block(z_sensor, d_near, d_far, elevations_deg, bottom, top, margin):
    """By hand: the falling beams that meet a block spanning horizontal distances [d_near, d_far]
    and heights [bottom, top] from a level lidar at z_sensor — a beam at height z + d tan(e) meets
    it when it is below the top by d_far and still above the bottom at d_near. With margin > 0
    only the beams that do so by at least margin (sure hits); margin < 0: every possible one."""
    out = []
    for e in elevations_deg:
        t = math.tan(math.radians(e))
        if t < 0 and z_sensor + d_far * t <= top - margin and z_sensor + d_near * t >= bottom + margin:
            out.append(e)
    return out


@pytest.mark.parametrize("foam", [False, True])
def test_low_rc_car_one_metre_ahead_is_missed_by_the_lidar_and_found_by_stereo(foam):
    # The car crosses the rover's path 1 m ahead of its bumper. Bare (top 0.15 m) it lies inside
    # the lowest beam's 1.63 m blind distance: the lidar alone finds nothing, the fused lidar +
    # stereo points do. With its foam block (seed 003 §2.1.2) the lowest beams land on the block:
    # the lidar alone finds it, with the rings counted here by hand.
    s = load_scenario(
        SCENARIOS / "blind_corner.yaml",
        "condition_1",
        [
            "ego.cruise_speed_mps: 0.0",
            "agents[0].speed_mps: 0.0",
            "perception_source: sensors",
            "localization: ground_truth",
            f"agents[0].foam_block: {str(foam).lower()}",
        ],
    )
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    x_car = -3.0 + built.ego.half_length + 1.0 + RC_CAR_HALF_WIDTH_M
    built.ego.joint.set_pose(pc, [-3.0, 0.0], 0.0)
    built.agents[0].joint.set_pose(pc, [x_car, 0.0], -math.pi / 2)  # 1 m ahead of the bumper
    sim.AdvanceTo(0.21)
    cfg = s.obstacle_detector
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    X_WB = built.plant.EvalBodyPoseInWorld(pc, built.ego.body)
    pts_B = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
    near = lambda clusters: [c for c in clusters if math.dist(c.p_W, (x_car, 0.0)) < 0.4]
    lidar_alone = near(segment(pts_B, scan.ring, X_WB, cfg))
    if not foam:
        assert not lidar_alone  # lidar alone: nothing
    else:
        x_lidar = -3.0 + lidar.X_BS.translation()[0]
        d_near, d_far = x_car - FOAM_HALF_WIDTH_M - x_lidar, x_car + FOAM_HALF_WIDTH_M - x_lidar
        z = lidar.X_BS.translation()[2]
        bottom = max(FOAM_BOTTOM_M, cfg.ground_clearance_m)
        sure = _rings_on_block(z, d_near, d_far, lidar.spec.elevations_deg, bottom, FOAM_TOP_M, 0.01)
        possible = _rings_on_block(z, d_near, d_far, lidar.spec.elevations_deg, bottom, FOAM_TOP_M, -0.01)
        assert len(sure) >= cfg.min_rings  # the geometry says: found
        (cluster,) = lidar_alone
        assert len(sure) <= cluster.rings <= len(possible), (sure, possible, cluster.rings)
    obstacles = built.detector.GetOutputPort("obstacles").Eval(built.detector.GetMyContextFromRoot(ctx))
    found = [o for o in obstacles if math.dist(o.p_W, (x_car, 0.0)) < 0.4]
    assert found, "lidar + stereo should find the RC car"
