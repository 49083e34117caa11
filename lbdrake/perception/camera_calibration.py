"""Seed 003's set-up of the pole camera before the trials (§2.5-2.6): the background of the empty
junction, the homography from the ground grid, and the MLR correction fitted on rendered
placements of an agent."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.sensors import RgbdSensor

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import project
from lbdrake.perception.camera_detector import (CameraCalibration, ReadNoise, apply_mlr, detect_blobs, expose,
                                                fit_mlr, grid_homography, to_ground)
from lbdrake.sensors.infrastructure_camera import GRID_ORIGIN, GRID_POINTS, GRID_SIZE_M, camera_pose, intrinsics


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
