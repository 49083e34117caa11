"""A prior map read from a point-cloud file (.pcd, .ply, ...): Open3D reads it; normals are the
file's, or estimated from the points' neighbourhoods when it has none (point-to-plane ICP and
the matcher's covariance need them). The map's key is the file's SHA-256."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from lbdrake.errors import ScenarioError
from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use
from lbdrake.mapping.prior_map import PriorMap

MAP_FILES = (".pcd", ".ply", ".xyz", ".xyzn", ".pts")
NORMAL_RADIUS_M, NORMAL_NEIGHBOURS = 0.5, 30
MIN_MAP_POINTS = 100


def read_map_file(path) -> PriorMap:
    """The map in ``path`` (ScenarioError naming the file when it is missing, unreadable, empty
    or not finite)."""
    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"{p}: no such map file")
    if p.suffix.lower() not in MAP_FILES:
        raise ScenarioError(f"{p}: not a point-cloud map ({', '.join(MAP_FILES)})")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        cloud = o3d.io.read_point_cloud(str(p))
    points = np.asarray(cloud.points, dtype=float)
    if len(points) < MIN_MAP_POINTS:
        raise ScenarioError(
            f"{p}: the map has {len(points)} points (it does not parse as {p.suffix} or is "
            f"empty; at least {MIN_MAP_POINTS} needed)"
        )
    if not np.isfinite(points).all():
        raise ScenarioError(f"{p}: the map has non-finite points")
    if not cloud.has_normals() or not np.isfinite(np.asarray(cloud.normals)).all():
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=NORMAL_RADIUS_M, max_nn=NORMAL_NEIGHBOURS))
    normals = np.asarray(cloud.normals, dtype=float)
    normals = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    return PriorMap(points, normals, hashlib.sha256(p.read_bytes()).hexdigest())
