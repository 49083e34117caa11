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
    if np.linalg.norm(right) < 1e-9:         # looking straight down or up
        right = np.array([0.0, -1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return RotationMatrix(np.column_stack([right, down, f]))


def project(points_W: np.ndarray, X_WC: RigidTransform, fx, fy, cx, cy) -> np.ndarray:
    p = (points_W - X_WC.translation()) @ X_WC.rotation().matrix()
    return np.stack([fx * p[:, 0] / p[:, 2] + cx, fy * p[:, 1] / p[:, 2] + cy], axis=1)
