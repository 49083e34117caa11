"""Seed 003's set-up of the pole camera before the trials (§2.5-2.6): the background of the empty
junction, the homography from the ground grid, and the MLR correction fitted on rendered
placements of an agent."""

from __future__ import annotations

import hashlib
import math
import zlib
from collections import OrderedDict

import numpy as np

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import project
from lbdrake.perception.camera_detector import (
    CameraCalibration,
    ReadNoise,
    apply_mlr,
    detect_blobs,
    expose,
    fit_mlr,
    grid_homography,
    grounded,
    image_points,
    to_ground,
    union_box,
)
from lbdrake.sensors.infrastructure_camera import camera_pose, intrinsics

# Renders of calibration placements, kept per process: a sweep's trials share a site (the same
# static scene, camera and agent models) and calibrate it on the same placements, so each
# worker renders them once. An entry is the patch of the render that differs from the empty
# scene's, keyed by the empty scene's image, the agent's visual geometry and the placement;
# the read noise (the trial's seed) is added afterwards, as for a fresh render.
_PATCHES: OrderedDict = OrderedDict()
_PATCH_BUDGET_BYTES = 256 * 2**20
_patch_bytes = 0  # held by _PATCHES


def calibrate(diagram, sensor, plant, cfg, detector_cfg, movers, samples, seed: int) -> CameraCalibration:
    """Background of the empty scene (every body in ``movers`` parked far away), the grid
    homography (``cfg``'s grid), and the MLR fit on sample placements: ``samples`` is a list of
    (planar joint, footprint centre in the body frame, [(x, y, yaw), ...]) — every agent placed
    along its own path. The fit pools them all, so it does not depend on the agents' order.
    Sample truth: the footprint centre at the joint's pose."""
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    sensor_context = sensor.GetMyContextFromRoot(context)
    for k, joint in enumerate(movers):
        joint.set_pose(plant_context, [200.0 + 10 * k, 200.0], 0.0)

    noise = ReadNoise(cfg.noise_sigma, (cfg.height, cfg.width, 3), seed + 1)

    def render():
        return sensor.color_image_output_port().Eval(sensor_context).data.copy()

    def image(rgba, frame: int | None):
        # As the camera delivers it; ``frame`` picks the read noise (None: noise-free).
        return expose(rgba, cfg.brightness, noise.frame(frame) if frame is not None else None)

    sensor.set_background(None)  # whole renders while calibrating
    empty = render()
    # The plant's own geometry (the camera may render from a copy of it: geometry/camera_scene.py).
    inspector = plant.get_geometry_query_input_port().Eval(plant_context).inspector()
    scene_key = (hashlib.sha1(empty).hexdigest(), empty.shape, tuple(cfg.position), tuple(cfg.look_at), cfg.hfov_deg)

    # The background model of the empty junction (noise-free: the mean of many frames).
    background = image(empty, None)
    X_WC = camera_pose(cfg)
    fx, fy, cx, cy = intrinsics(cfg)
    H, residual = grid_homography(
        X_WC, fx, fy, cx, cy, tuple(cfg.grid_origin), cfg.grid_size_m, cfg.grid_points, pixel_noise_px=0.1, seed=seed
    )
    if not samples:
        # Nothing to place: no correction beyond the homography.
        sensor.set_background(empty)
        return CameraCalibration(
            H=H,
            mlr=np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
            grid_residual_m=residual,
            raw_error_m=np.nan,
            corrected_error_m=np.nan,
            background=background,
        )
    pairs = []
    for joint, centre_B, placements in samples:
        looks = appearance(plant, inspector, joint)
        for x, y, yaw in placements:
            # The noise frame follows from the placement, not from the order of the placements.
            placement = f"{x:.6f} {y:.6f} {yaw:.6f}"
            key = (scene_key, looks, placement)
            if key not in _PATCHES:
                joint.set_pose(plant_context, [x, y], yaw)
                _keep_patch(key, empty, render())
                joint.set_pose(plant_context, [200.0, 250.0], 0.0)  # out of view again
            boxes = detect_blobs(
                image(_with_patch(empty, _PATCHES[key]), zlib.crc32(placement.encode())), background, detector_cfg
            )
            if not boxes:
                continue
            # Only this agent is in the scene: all foreground is it (a car's body and cabin, or a
            # walker's legs and torso, may come out as separate blobs).
            box = union_box(boxes)
            if not grounded([box], cfg.height):
                continue
            c, s_ = math.cos(yaw), math.sin(yaw)
            truth = (x + c * centre_B[0] - s_ * centre_B[1], y + s_ * centre_B[0] + c * centre_B[1])
            pairs.append((tuple(to_ground(H, image_points([box], detector_cfg.image_point))[0]), truth))
    A, err_raw, err_fit = _fit_held_out(pairs, sum(len(p) for _, _, p in samples), cfg, detector_cfg)
    sensor.set_background(empty)  # the changed-region renders paste into the empty scene
    return CameraCalibration(
        H=H,
        mlr=A,
        grid_residual_m=residual,
        raw_error_m=err_raw,
        corrected_error_m=err_fit,
        background=background,
        samples=len(pairs),
    )


def _fit_held_out(pairs: list, tried: int, cfg, detector_cfg) -> tuple[np.ndarray, float, float]:
    """The MLR correction from (raw ground point, truth) pairs, with the mean error before and
    after it on held-out placements (fit on every other one, measured on the rest)."""
    if len(pairs) < 6:
        raise ScenarioError(
            f"field 'infrastructure_camera': calibration found the agents in only {len(pairs)} of "
            f"{tried} sample placements (is the junction in view and lit? brightness "
            f"{cfg.brightness}, detector.diff_threshold {detector_cfg.diff_threshold})"
        )
    pairs = sorted(pairs, key=lambda pr: pr[1])  # the same fit whatever the agents' order
    raw, truth = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    fit, held = np.arange(len(raw)) % 2 == 0, np.arange(len(raw)) % 2 == 1
    A = fit_mlr(raw[fit], truth[fit])
    err_raw = float(np.mean(np.linalg.norm(raw[held] - truth[held], axis=1)))
    err_fit = float(np.mean(np.linalg.norm(apply_mlr(A, raw[held]) - truth[held], axis=1)))
    return fit_mlr(raw, truth), err_raw, err_fit  # the correction used in the run: all placements


def appearance(plant, inspector, joint) -> str:
    """What the camera sees of what ``joint`` moves (its body and every body beyond it, a
    wheel too): their visual geometries' shapes, poses and perception properties, as a digest."""
    h = hashlib.sha1()
    bodies = [plant.get_body(i) for i in sorted(plant.GetBodiesKinematicallyAffectedBy([joint.index()]))]
    for gid in (g for b in bodies for g in plant.GetVisualGeometriesForBody(b)):
        h.update(inspector.GetName(gid).encode())
        h.update(repr(inspector.GetShape(gid)).encode())
        h.update(inspector.GetPoseInFrame(gid).GetAsMatrix4().tobytes())
        props = inspector.GetPerceptionProperties(gid)
        if props is not None:
            for group in sorted(props.GetGroupNames()):
                for name, value in sorted(props.GetPropertiesInGroup(group).items()):
                    h.update(f"{group}/{name}={value.get_value()!r}".encode())
    return h.hexdigest()


def clear_kept_renders() -> None:
    """Forgets every kept calibration render (the next calibration renders afresh)."""
    global _patch_bytes
    _PATCHES.clear()
    _patch_bytes = 0


def _changed(rgba: np.ndarray, empty: np.ndarray) -> np.ndarray:
    """The pixels where ``rgba`` differs from ``empty``: ``(rgba != empty).any(axis=2)``, as one
    32-bit compare per pixel for the renderer's RGBA bytes (eight times faster)."""
    if (
        rgba.dtype == empty.dtype == np.uint8
        and rgba.shape == empty.shape
        and rgba.shape[-1] == 4
        and rgba.flags.c_contiguous
        and empty.flags.c_contiguous
    ):
        return rgba.view(np.uint32)[..., 0] != empty.view(np.uint32)[..., 0]
    return (rgba != empty).any(axis=2)


def _keep_patch(key, empty: np.ndarray, rgba: np.ndarray) -> None:
    """Keeps the box of ``rgba`` that differs from ``empty`` (none: the agent out of sight)."""
    rows, cols = np.nonzero(_changed(rgba, empty))
    if len(rows) == 0:
        patch = (0, 0, rgba[:0, :0].copy())
    else:
        r0, c0 = int(rows.min()), int(cols.min())
        patch = (r0, c0, rgba[r0 : int(rows.max()) + 1, c0 : int(cols.max()) + 1].copy())
    global _patch_bytes
    _PATCHES[key] = patch
    _patch_bytes += patch[2].nbytes
    while _patch_bytes > _PATCH_BUDGET_BYTES and len(_PATCHES) > 1:
        _patch_bytes -= _PATCHES.popitem(last=False)[1][2].nbytes


def _with_patch(empty: np.ndarray, patch) -> np.ndarray:
    r0, c0, pixels = patch
    out = empty.copy()
    out[r0 : r0 + pixels.shape[0], c0 : c0 + pixels.shape[1]] = pixels
    return out


def calibration_placements(
    path, cfg, s_from: float = 0.0, step_m: float = 0.5, offsets_m=(-0.4, 0.0, 0.4), margin_px: int = 40
) -> list:
    """RC-car placements (x, y, yaw) along its path from arc length ``s_from`` (negative: the
    approach before the path's first point) and beside it, heading down the path, kept where
    the camera sees the ground well inside its image and within its range."""
    out = []
    # On a lattice of step_m from the path's start, so that trials starting their agents at
    # different places share the site's placements (and their renders).
    s_first = math.ceil(s_from / step_m - 1e-9) * step_m
    for s in np.arange(s_first, path.length + 1e-9, step_m):
        p, yaw = path.point_at(s), path.heading_at(s)
        left = np.array([-math.sin(yaw), math.cos(yaw)])
        out.extend((float(q[0]), float(q[1]), yaw) for q in (p + d * left for d in offsets_m))
    if not out:
        return out
    X_WC = camera_pose(cfg)
    pts = np.array([[x, y, 0.0] for x, y, _ in out])
    uv = project(pts, X_WC, *intrinsics(cfg))
    rel = pts - X_WC.translation()
    keep = (
        (rel @ X_WC.rotation().matrix()[:, 2] > 0.5)
        & (np.linalg.norm(rel, axis=1) < cfg.max_range_m)
        & (uv[:, 0] > margin_px)
        & (uv[:, 0] < cfg.width - margin_px)
        & (uv[:, 1] > margin_px)
        & (uv[:, 1] < cfg.height - margin_px)
    )
    return [pl for pl, k in zip(out, keep) if k]
