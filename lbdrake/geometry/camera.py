"""Pinhole camera geometry shared by the stereo camera, the pole camera and their perception
(C frame: x right, y down, z forward)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


def camera_rotation(position, look_at) -> RotationMatrix:
    """R_WC of a camera at ``position`` looking at ``look_at`` (C: x right, y down, z forward)."""
    f = np.asarray(look_at, float) - np.asarray(position, float)
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:  # looking straight down or up
        right = np.array([0.0, -1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return RotationMatrix(np.column_stack([right, down, f]))


def in_camera(points_W: np.ndarray, X_WC: RigidTransform) -> np.ndarray:
    """The points (N, 3) in the camera frame C (x right, y down, z forward: z is the depth)."""
    return (points_W - X_WC.translation()) @ X_WC.rotation().matrix()


def pixels(p_C: np.ndarray, fx, fy, cx, cy) -> np.ndarray:
    """Pinhole image coordinates (N, 2) of camera-frame points in front of the camera."""
    return np.stack([fx * p_C[:, 0] / p_C[:, 2] + cx, fy * p_C[:, 1] / p_C[:, 2] + cy], axis=1)


def project(points_W: np.ndarray, X_WC: RigidTransform, fx, fy, cx, cy) -> np.ndarray:
    return pixels(in_camera(points_W, X_WC), fx, fy, cx, cy)
