"""The stereo camera block: depth error against a plane, disparity units, fusion, seed 003's
low RC car, bad configurations."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from conftest import DIAGRAMS
from stereo_scenes import depth_errors, stereo_rig
from lbdrake.builder import build
from lbdrake.perception.lidar_stereo_fusion import FusionConfig, fuse
from lbdrake.perception.obstacle_detector import ObstacleDetectorConfig, segment
from lbdrake.scenario import ScenarioError, load_scenario
from lbdrake.messages import LidarScan
from lbdrake.sensors.lidar import MountConfig
from lbdrake.sensors.stereo_camera import StereoCameraConfig, depth_from_disparity, disparity_full, sgbm

RIG = StereoCameraConfig(mount=MountConfig(xyz=[0.0, 0.0475, 0.0], rpy_deg=[0, 0, 0]), max_depth_m=12.0)


def test_d455_preset():
    c = StereoCameraConfig()
    assert c.baseline_m == 0.095 and (c.width, c.height) == (640, 480)
    assert (c.hfov_deg, c.vfov_deg) == (87.0, 58.0)


@pytest.mark.parametrize("mode", ["full", "fast"])
def test_depth_error_against_a_plane_follows_z_squared(mode):
    # RMS of the depth error along each pixel's ray, against Z^2 sigma_d / (f B). SGBM also
    # returns a few gross mismatches; those (beyond 6 predicted sigmas) are counted, not averaged.
    # The plane is slanted, so each pixel is compared with the prediction at its own depth.
    cfg = dc.replace(RIG, mode=mode)
    for Z in (1.0, 2.0, 4.0, 6.0, 8.0):
        err, z_true, pts, _ = depth_errors(cfg, Z)
        assert len(err) > 5000
        predicted = z_true ** 2 * cfg.disparity_sigma_px / (cfg.fx * cfg.baseline_m)
        gross = np.abs(err) > 6 * predicted
        assert gross.mean() < 0.02, f"{gross.mean():.1%} gross errors at {Z} m"
        ratio = math.sqrt(np.mean((err[~gross] / predicted[~gross]) ** 2))
        assert abs(np.median(err)) < 0.5 * np.median(predicted) + 0.002, f"median at {Z} m"
        assert 1 / 1.5 <= ratio <= 1.5, f"{mode} at {Z} m: rms / (Z^2 sigma_d / f B) = {ratio:.2f}"


def test_disparity_units_sign_and_pixel():
    # A textured box face at a known point: it lands at the predicted pixel with d = f B / Z.
    Z, X, Y = 3.0, 0.4, -0.2                       # camera frame: right, down, forward
    X_BC = RIG.X_BC_left()
    p_B = X_BC @ np.array([X, Y, Z])
    shapes = [("target", Box(0.02, 0.8, 0.8), RigidTransform(p_B + [0.01, 0, 0]), "speckle")]
    diagram, ctx, stereo = stereo_rig(RIG, shapes)
    sctx = stereo.GetMyMutableContextFromRoot(ctx)
    stereo.ExecuteForcedEvents(sctx)
    d = stereo.GetOutputPort("disparity").Eval(sctx)
    u = RIG.fx * X / Z + RIG.cx
    v = RIG.fy * Y / Z + RIG.cy
    patch = d[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4]
    assert np.all(patch > 0)                                     # positive, in pixels (not x16)
    # A fronto-parallel face: SGBM's sub-pixel estimate locks by up to ~0.3 px.
    assert np.median(patch) == pytest.approx(RIG.fx * RIG.baseline_m / Z, abs=0.4)
    pts = stereo.GetOutputPort("points").Eval(sctx)
    k = np.argmin(np.linalg.norm(pts.xyz[:, :2] / pts.xyz[:, 2:3] - [X / Z, Y / Z], axis=1))
    assert pts.xyz[k] == pytest.approx([X, Y, Z], abs=0.12)
    assert depth_from_disparity(np.array([RIG.fx * RIG.baseline_m / Z]), RIG.fx, RIG.baseline_m)[0] == pytest.approx(Z)


def test_opencv_fixed_point_is_undone():
    rng = np.random.default_rng(0)
    left = (rng.random((120, 200)) * 255).astype(np.uint8)
    left = np.asarray(__import__("cv2").GaussianBlur(left, (0, 0), 1.0))
    shift = 12
    right = np.roll(left, -shift, axis=1)
    d = disparity_full(left, right, sgbm(dc.replace(RIG, num_disparities=32)))
    assert np.median(d[20:100, 60:180]) == pytest.approx(shift, abs=0.1)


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
    stereo = LidarScan(sensor="stereo", stamp=0.0, xyz=xyz.astype(np.float32), intensity=np.zeros(u.size, np.float32),
                       ring=(v // 16).astype(np.uint16), time=np.zeros(u.size, np.float32), range=z_meas.astype(np.float32))
    # Lidar: the same plane, sparse (every 3rd stereo pixel), in a lidar frame S = camera frame.
    sel = np.arange(0, u.size, 3)
    lz = z[sel]
    lxyz = np.stack([(u[sel] - cam.cx) / cam.fx * lz, (v[sel] - cam.cy) / cam.fy * lz, lz], axis=1)
    lidar = LidarScan(sensor="lidar", stamp=0.0, xyz=lxyz.astype(np.float32), intensity=np.zeros(sel.size, np.float32),
                      ring=np.zeros(sel.size, np.uint16), time=np.zeros(sel.size, np.float32), range=lz.astype(np.float32))
    fused, keep = fuse(lidar, stereo, RigidTransform(), cam, FusionConfig())
    assert not keep[bad].any()                                  # every outlier rejected
    good = np.setdiff1d(np.arange(u.size), bad)
    assert keep[good].mean() > 0.99                             # inliers kept
    assert len(fused) == len(lidar) + keep.sum()


@pytest.mark.parametrize("foam", [False])
def test_low_rc_car_one_metre_ahead_is_missed_by_the_lidar_and_found_by_stereo(foam):
    s = load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_1", [
        "ego.cruise_speed_mps: 0.0", "agents[0].speed_mps: 0.0", "perception_source: sensors",
        "localization: ground_truth"])
    built = build(s)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    pc = built.plant.GetMyMutableContextFromRoot(ctx)
    built.ego.joint.set_pose(pc, [-3.0, 0.0], 0.0)
    built.agents[0].joint.set_pose(pc, [-3.0 + 0.3 + 1.0 + 0.1, 0.0], -math.pi / 2)    # 1 m ahead of the bumper
    sim.AdvanceTo(0.21)
    cfg = s.obstacle_detector
    lidar = built.lidars[0]
    scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
    X_WB = built.plant.EvalBodyPoseInWorld(pc, built.ego.body)
    pts_B = scan.xyz.astype(float) @ lidar.X_BS.rotation().matrix().T + lidar.X_BS.translation()
    near = lambda clusters: [c for c in clusters if math.dist(c.p_W, (-1.6, 0.0)) < 0.4]
    assert not near(segment(pts_B, scan.ring, X_WB, cfg))                       # lidar alone: nothing
    obstacles = built.detector.GetOutputPort("obstacles").Eval(built.detector.GetMyContextFromRoot(ctx))
    found = [o for o in obstacles if math.dist(o.p_W, (-1.6, 0.0)) < 0.4]
    assert found, "lidar + stereo should find the RC car"


@pytest.mark.parametrize("override,field", [
    ("ego.stereo.baseline_m: 0", "ego.stereo.baseline_m"),
    ("ego.stereo.width: 8", "ego.stereo.width"),
    ("ego.stereo.hfov_deg: 200", "ego.stereo.hfov_deg"),
    ("ego.stereo.num_disparities: 100", "ego.stereo.num_disparities"),
    ("ego.stereo.block_size: 6", "ego.stereo.block_size"),
])
def test_bad_stereo_config_names_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        load_scenario(DIAGRAMS / "blind_corner.yaml", "condition_1", [override])
