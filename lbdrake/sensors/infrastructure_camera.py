"""The pole camera of seed 003 §2.4-2.6: a world-fixed Drake ``RgbdSensor`` (RenderEngineVtk),
2.5 m up, 640 x 480 at 30 fps, looking at the junction. Its images go to the
``CameraDetector`` (perception) and from there over the V2I link to the rover.

``calibrate`` does what the paper's set-up does once before the trials: an image of the empty
junction (the background), the 7 x 7 point ground grid for the homography, and sample placements
of the RC car for the multiple-linear-regression correction (seed 003 §2.5, §3.4.1)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera,
                              MakeRenderEngineVtk, RenderCameraCore, RenderEngineVtkParams)
from pydrake.math import RigidTransform
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from lbdrake.perception.camera_detector import (CameraCalibration, ReadNoise, apply_mlr, detect_blobs, fit_mlr,
                                                expose, grid_homography, project, to_ground)
from lbdrake.perception.oracle import camera_rotation
from lbdrake.sensors.stereo_camera import RENDERER
from lbdrake.errors import ScenarioError

# Seed 003 §2.5: a 3 x 3 m grid of 7 x 7 points on the floor of the junction.
GRID_ORIGIN = (0.25, -1.5)
GRID_SIZE_M = 3.0
GRID_POINTS = 7


def intrinsics(cfg) -> tuple[float, float, float, float]:
    fx = cfg.width / 2.0 / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    return fx, fx, cfg.width / 2.0, cfg.height / 2.0


def camera_pose(cfg) -> RigidTransform:
    """X_WC of the pole camera (C: x right, y down, z forward)."""
    return RigidTransform(camera_rotation(cfg.position, cfg.look_at), np.asarray(cfg.position, float))


def add_infrastructure_camera(builder, scene_graph, cfg, name: str = "pole_camera") -> RgbdSensor:
    if not scene_graph.HasRenderer(RENDERER):
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
    fx, fy, cx, cy = intrinsics(cfg)
    info = CameraInfo(cfg.width, cfg.height, fx, fy, cx, cy)
    core = RenderCameraCore(RENDERER, info, ClippingRange(0.05, 100.0), RigidTransform())
    sensor = builder.AddSystem(RgbdSensor(scene_graph.world_frame_id(), camera_pose(cfg),
                                          ColorRenderCamera(core, False),
                                          DepthRenderCamera(core, DepthRange(0.1, 60.0))))
    sensor.set_name(name)
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    return sensor


def check_sees_junction(cfg) -> None:
    """The calibration grid must be in front of the camera and inside its image."""
    X_WC = camera_pose(cfg)
    xs = GRID_ORIGIN[0] + np.linspace(0, GRID_SIZE_M, GRID_POINTS)
    ys = GRID_ORIGIN[1] + np.linspace(0, GRID_SIZE_M, GRID_POINTS)
    g = np.array([(x, y, 0.0) for x in xs for y in ys])
    depth = (g - X_WC.translation()) @ X_WC.rotation().matrix()[:, 2]
    uv = project(g, X_WC, *intrinsics(cfg))
    inside = (depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 0] < cfg.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cfg.height)
    if not inside.all():
        raise ScenarioError(
            f"field 'infrastructure_camera': the camera at {list(cfg.position)} looking at {list(cfg.look_at)} "
            f"does not see the junction: {int((~inside).sum())} of {len(g)} calibration grid points "
            f"(x {xs[0]:.2f}..{xs[-1]:.2f}, y {ys[0]:.2f}..{ys[-1]:.2f} m) fall outside its image")


def calibrate(diagram, sensor: RgbdSensor, plant, cfg, detector_cfg, movers, samples_xy_yaw,
              sample_body, seed: int) -> CameraCalibration:
    """Background of the empty scene (every body in ``movers`` parked far away), the grid
    homography, and the MLR fit on the RC car (``sample_body``) placed at ``samples_xy_yaw``.
    Sample truth: the footprint centre of the body's planar joint position."""
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sensor_context = sensor.GetMyContextFromRoot(context)
    for k, joint in enumerate(movers):
        joint.set_pose(plant_context, [200.0 + 10 * k, 200.0], 0.0)

    noise = ReadNoise(cfg.noise_sigma, (cfg.height, cfg.width, 3), seed + 1)
    frames = iter(range(10 ** 6))

    def image(with_noise=True):
        # As the camera delivers it (a copy: the port's image buffer is reused).
        return expose(sensor.color_image_output_port().Eval(sensor_context).data, cfg.brightness,
                      noise.frame(next(frames)) if with_noise else None)

    # The background model of the empty junction (noise-free: the mean of many frames).
    background = image(with_noise=False)
    X_WC = camera_pose(cfg)
    fx, fy, cx, cy = intrinsics(cfg)
    H, residual = grid_homography(X_WC, fx, fy, cx, cy, GRID_ORIGIN, GRID_SIZE_M, GRID_POINTS,
                                  pixel_noise_px=0.1, seed=seed)
    if sample_body is None:
        # Nothing to place: no correction beyond the homography.
        return CameraCalibration(H=H, mlr=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), grid_residual_m=residual,
                                 raw_error_m=np.nan, corrected_error_m=np.nan, background=background)
    joint, centre_B = sample_body
    raw, truth = [], []
    for x, y, yaw in samples_xy_yaw:
        joint.set_pose(plant_context, [x, y], yaw)
        boxes = detect_blobs(image(), background, detector_cfg)
        if len(boxes) != 1:
            continue
        bx, by, bw, bh = boxes[0]
        raw.append(to_ground(H, np.array([[bx + bw / 2.0, by + bh / 2.0]]))[0])
        c, s_ = math.cos(yaw), math.sin(yaw)
        truth.append((x + c * centre_B[0] - s_ * centre_B[1], y + s_ * centre_B[0] + c * centre_B[1]))
    if len(raw) < 6:
        raise ScenarioError(
            f"field 'infrastructure_camera': calibration found the RC car in only {len(raw)} of "
            f"{len(samples_xy_yaw)} sample placements (is the junction in view and lit? brightness "
            f"{cfg.brightness}, detector.diff_threshold {detector_cfg.diff_threshold})")
    raw, truth = np.asarray(raw), np.asarray(truth)
    # Fit on every other placement, measure on the ones left out.
    fit, held = np.arange(len(raw)) % 2 == 0, np.arange(len(raw)) % 2 == 1
    A = fit_mlr(raw[fit], truth[fit])
    err_raw = float(np.mean(np.linalg.norm(raw[held] - truth[held], axis=1)))
    err_fit = float(np.mean(np.linalg.norm(apply_mlr(A, raw[held]) - truth[held], axis=1)))
    A = fit_mlr(raw, truth)            # the correction used in the run: all placements
    return CameraCalibration(H=H, mlr=A, grid_residual_m=residual, raw_error_m=err_raw,
                             corrected_error_m=err_fit, background=background, samples=len(raw))


def calibration_placements(path, cfg, s_from: float = 0.0, step_m: float = 0.5,
                           offsets_m=(-0.4, 0.0, 0.4), margin_px: int = 40) -> list:
    """RC-car placements (x, y, yaw) along its path from arc length ``s_from`` (negative: the
    approach before the path's first point) and beside it, heading down the path, kept where
    the camera sees the ground well inside its image and within its range."""
    out = []
    for s in np.arange(s_from, path.length + 1e-9, step_m):
        p, yaw = path.point_at(s), path.heading_at(s)
        left = np.array([-math.sin(yaw), math.cos(yaw)])
        out.extend((float(q[0]), float(q[1]), yaw) for q in (p + d * left for d in offsets_m))
    if not out:
        return out
    X_WC = camera_pose(cfg)
    pts = np.array([[x, y, 0.0] for x, y, _ in out])
    uv = project(pts, X_WC, *intrinsics(cfg))
    rel = pts - X_WC.translation()
    keep = ((rel @ X_WC.rotation().matrix()[:, 2] > 0.5) & (np.linalg.norm(rel, axis=1) < cfg.max_range_m)
            & (uv[:, 0] > margin_px) & (uv[:, 0] < cfg.width - margin_px)
            & (uv[:, 1] > margin_px) & (uv[:, 1] < cfg.height - margin_px))
    return [pl for pl, k in zip(out, keep) if k]
