"""The stereo camera block: depth error against a plane, disparity units and OpenCV's fixed
point, the D455 preset, bad configurations."""

import dataclasses as dc
import math

import numpy as np
import pytest
from pydrake.geometry import Box
from pydrake.math import RigidTransform, RollPitchYaw
from stereo_scenes import depth_errors, stereo_rig

from conftest import SCENARIOS
from lbdrake.errors import ScenarioError
from lbdrake.scenario import load_scenario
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
        predicted = z_true**2 * cfg.disparity_sigma_px / (cfg.fx * cfg.baseline_m)
        gross = np.abs(err) > 6 * predicted
        assert gross.mean() < 0.02, f"{gross.mean():.1%} gross errors at {Z} m"
        ratio = math.sqrt(np.mean((err[~gross] / predicted[~gross]) ** 2))
        assert abs(np.median(err)) < 0.5 * np.median(predicted) + 0.002, f"median at {Z} m"
        assert 1 / 1.5 <= ratio <= 1.5, f"{mode} at {Z} m: rms / (Z^2 sigma_d / f B) = {ratio:.2f}"


def test_disparity_units_sign_and_pixel():
    # A textured box face at a known point: it lands at the predicted pixel with d = f B / Z.
    Z, X, Y = 3.0, 0.4, -0.2  # camera frame: right, down, forward
    X_BC = RIG.X_BC_left()
    p_B = X_BC @ np.array([X, Y, Z])
    shapes = [("target", Box(0.02, 0.8, 0.8), RigidTransform(p_B + [0.01, 0, 0]), "speckle")]
    diagram, ctx, stereo = stereo_rig(RIG, shapes)
    sctx = stereo.GetMyMutableContextFromRoot(ctx)
    stereo.ExecuteForcedEvents(sctx)
    d = stereo.GetOutputPort("disparity").Eval(sctx)
    u = RIG.fx * X / Z + RIG.cx
    v = RIG.fy * Y / Z + RIG.cy
    patch = d[int(v) - 3 : int(v) + 4, int(u) - 3 : int(u) + 4]
    assert np.all(patch > 0)  # positive, in pixels (not x16)
    # A fronto-parallel face: SGBM's sub-pixel estimate locks by up to ~0.3 px.
    assert np.median(patch) == pytest.approx(RIG.fx * RIG.baseline_m / Z, abs=0.4)
    pts = stereo.GetOutputPort("points").Eval(sctx)
    k = np.argmin(np.linalg.norm(pts.xyz[:, :2] / pts.xyz[:, 2:3] - [X / Z, Y / Z], axis=1))
    assert pts.xyz[k] == pytest.approx([X, Y, Z], abs=0.12)
    assert depth_from_disparity(np.array([RIG.fx * RIG.baseline_m / Z]), RIG.fx, RIG.baseline_m)[0] == pytest.approx(Z)


@pytest.mark.parametrize("dropout", [0.0, 0.3])
def test_fast_mode_points_are_the_disparity_images_pixels(dropout):
    # Fast mode computes the points' pixels only, and the disparity image when it is asked for:
    # each point is the image's disparity at its pixel (Z = f B / d), every valid pixel of the
    # output grid is a point, and the dropped pixels are the configured fraction of the image.
    cfg = dc.replace(RIG, mode="fast", fast_dropout=dropout)
    shapes = [("wall", Box(0.02, 20.0, 20.0), RigidTransform([4.0, 0.0, 0.0]), None)]
    diagram, ctx, stereo = stereo_rig(cfg, shapes, seed=3)
    sctx = stereo.GetMyMutableContextFromRoot(ctx)
    stereo.ExecuteForcedEvents(sctx)
    pts = stereo.GetOutputPort("points").Eval(sctx)
    d = stereo.GetOutputPort("disparity").Eval(sctx)
    s = cfg.point_stride
    assert d.shape == (math.ceil(cfg.height / s), math.ceil(cfg.width / s))  # the output pixels'
    z = depth_from_disparity(d.ravel(), cfg.fx, cfg.baseline_m)
    valid = (z >= cfg.min_depth_m) & (z <= cfg.max_depth_m)
    assert len(pts.xyz) == int(valid.sum()) > 0.5 * (1 - dropout) * z.size
    np.testing.assert_array_equal(pts.range, z[valid].astype(np.float32))
    assert np.mean(d == 0) == pytest.approx(dropout, abs=0.01)
    # The wall is 4 m ahead: f B / Z within the noise.
    assert np.median(d[d > 0]) == pytest.approx(cfg.fx * cfg.baseline_m / 4.0, abs=3 * cfg.disparity_sigma_px)


@pytest.mark.parametrize("mode", ["full", "fast"])
def test_each_rendered_depth_pixel_is_the_depth_along_the_ray_lbdrake_unprojects(mode):
    # A wall turned 50 deg about z and 30 deg about y: the depth changes by ~1.5 cm a pixel
    # across the image, so a render sampling another ray than ((u - cx) / fx, (v - cy) / fy, 1)
    # by half a pixel (Drake's pixel centres are at k + 1/2) is off by ~7 mm. Full mode's left
    # depth at every pixel; fast mode's at the output pixels (u, v) = (s i, s j) only.
    cfg = dc.replace(RIG, mode=mode)
    X_WG = RigidTransform(RollPitchYaw(0.0, math.radians(30), math.radians(50)), [4.0, 0.0, 0.0])
    diagram, ctx, _ = stereo_rig(cfg, [("wall", Box(0.02, 30.0, 30.0), X_WG, None)])
    name = f"{cfg.name}_left" if mode == "full" else f"{cfg.name}_grid_depth"
    camera = diagram.GetSubsystemByName(name)
    Z = camera.depth_image_32F_output_port().Eval(camera.GetMyContextFromRoot(ctx)).data[:, :, 0]
    s = 1 if mode == "full" else cfg.point_stride
    assert Z.shape == (math.ceil(cfg.height / s), math.ceil(cfg.width / s))
    j, i = np.mgrid[0 : Z.shape[0], 0 : Z.shape[1]]
    rays_C = np.stack([(s * i - cfg.cx) / cfg.fx, (s * j - cfg.cy) / cfg.fy, np.ones(i.shape)], axis=-1)
    X_WC = cfg.X_BC_left()  # the rig body is the world frame
    n_W = X_WG.rotation().matrix()[:, 0]  # the wall's thin axis; its face 1 cm towards the camera
    face = X_WG.translation() - 0.01 * n_W
    o = X_WC.translation()
    along = (face - o) @ n_W / (rays_C @ (X_WC.rotation().matrix().T @ n_W))  # Z, as the rays' z is 1
    seen = np.isfinite(Z) & (along > 0.1) & (along < 12.0)
    assert seen.mean() > 0.7  # the rest: beyond 12 m or off the wall
    np.testing.assert_allclose(Z[seen], along[seen], atol=1e-3)


def test_opencv_fixed_point_is_undone():
    rng = np.random.default_rng(0)
    left = (rng.random((120, 200)) * 255).astype(np.uint8)
    left = np.asarray(__import__("cv2").GaussianBlur(left, (0, 0), 1.0))
    shift = 12
    right = np.roll(left, -shift, axis=1)
    d = disparity_full(left, right, sgbm(dc.replace(RIG, num_disparities=32)))
    assert np.median(d[20:100, 60:180]) == pytest.approx(shift, abs=0.1)


@pytest.mark.parametrize(
    "override,field",
    [
        ("ego.stereo.baseline_m: 0", "ego.stereo.baseline_m"),
        ("ego.stereo.width: 8", "ego.stereo.width"),
        ("ego.stereo.hfov_deg: 200", "ego.stereo.hfov_deg"),
        ("ego.stereo.num_disparities: 100", "ego.stereo.num_disparities"),
        ("ego.stereo.block_size: 6", "ego.stereo.block_size"),
    ],
)
def test_bad_stereo_config_names_the_field(override, field):
    with pytest.raises(ScenarioError, match=field.replace(".", r"\.")):
        load_scenario(SCENARIOS / "blind_corner.yaml", "condition_1", [override])
