"""The prior HD point-cloud map: the world's static surfaces, sampled, cached on disk.

Seed 002 §3.2 builds its map with a mapping drive; a simulator knows the surfaces exactly, so
lbdrake samples them: every static perception geometry is meshed, points are drawn uniformly
over its area (one per ``resolution_m`` squared, Open3D, fixed seed), the ground only around the
structure, and the cloud is voxel-filtered. Maps are cached under ``$LBDRAKE_CACHE`` (default
``~/.cache/lbdrake/maps``), keyed by a hash of the geometry and the settings, so a world is
sampled once.
"""

import dataclasses as dc
import hashlib
import os
from pathlib import Path

import numpy as np
import open3d as o3d
from pydrake.geometry import GeometrySet, HalfSpace, Role

from lbdrake.geometry.scene_raycaster import shape_to_open3d
from lbdrake.errors import ScenarioError

_VERSION = 3    # bump when the sampling changes: it is part of the cache key


@dc.dataclass
class PriorMapConfig:
    resolution_m: float = 0.1
    ground_resolution_m: float = 0.3
    # How far beyond the structure the ground is mapped.
    ground_margin_m: float = 3.0
    # Thin slabs or tiles larger than this (m^2) with their top at ground level are the ground:
    # sampled at the ground resolution, upward faces only, around the structure.
    ground_min_area_m2: float = 4.0
    use_cache: bool = True

    def validate(self, prefix: str) -> None:
        for name in ("resolution_m", "ground_resolution_m", "ground_min_area_m2"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0")


@dc.dataclass(frozen=True)
class PriorMap:
    points: np.ndarray       # (N, 3) world frame
    normals: np.ndarray      # (N, 3)
    key: str

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(axis=0), self.points.max(axis=0)

    def covers(self, xy, margin: float = 0.0) -> bool:
        lo, hi = self.bounds
        return bool(lo[0] - margin <= xy[0] <= hi[0] + margin and lo[1] - margin <= xy[1] <= hi[1] + margin)

    def cloud(self) -> o3d.geometry.PointCloud:
        c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        c.normals = o3d.utility.Vector3dVector(self.normals)
        return c


def _cache_dir() -> Path:
    return Path(os.environ.get("LBDRAKE_CACHE", Path.home() / ".cache" / "lbdrake")) / "maps"


def _geometry_key(items, config: PriorMapConfig) -> str:
    h = hashlib.sha1()
    h.update(f"v{_VERSION} {dc.astuple(config)[:-1]}".encode())
    for name, shape, X in items:
        h.update(name.encode())
        h.update(repr(shape).encode())
        h.update(np.round(X.GetAsMatrix4(), 6).tobytes())
    return h.hexdigest()[:16]


def build_prior_map(inspector, static_poses: dict, config: PriorMapConfig) -> PriorMap:
    """Samples every perception geometry fixed to the world (frames in ``static_poses``, or the
    world frame itself)."""
    world = inspector.world_frame_id()
    items = []
    for gid in sorted(inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), Role.kPerception),
                      key=lambda g: g.get_value()):
        frame = inspector.GetFrameId(gid)
        if frame != world and frame not in static_poses:
            continue
        X_WF = static_poses.get(frame)
        X_WG = (X_WF @ inspector.GetPoseInFrame(gid)) if X_WF is not None else inspector.GetPoseInFrame(gid)
        items.append((inspector.GetName(gid), inspector.GetShape(gid), X_WG))
    key = _geometry_key(items, config)
    path = _cache_dir() / f"{key}.npz"
    if config.use_cache and path.is_file():
        with np.load(path) as d:
            return PriorMap(d["points"], d["normals"], key)
    o3d.utility.random.seed(0)
    small, large = [], []
    for name, shape, X in items:
        mesh = shape_to_open3d(shape)
        mesh.transform(X.GetAsMatrix4())
        mesh.compute_triangle_normals()
        area = mesh.get_surface_area()
        # The ground: a half-space, or a large thin slab whose top is at ground level.
        top = np.asarray(mesh.vertices)[:, 2].max()
        is_large = isinstance(shape, HalfSpace) or (
            area > config.ground_min_area_m2 and np.ptp(np.asarray(mesh.vertices)[:, 2]) <= 0.3 and top <= 0.05)
        res = config.ground_resolution_m if is_large else config.resolution_m
        n = max(10, int(area / res ** 2))
        if is_large and isinstance(shape, HalfSpace):
            n = 0   # sampled below, only where the structure is
        pcd = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True) if n else None
        (large if is_large else small).append((pcd, mesh, res))
    clouds = [p for p, _, _ in small if p is not None]
    if not clouds:
        raise ValueError("the world has no static perception geometry to map")
    structure = clouds[0]
    for c in clouds[1:]:
        structure += c
    lo, hi = np.asarray(structure.points).min(axis=0), np.asarray(structure.points).max(axis=0)
    lo[:2] -= config.ground_margin_m
    hi[:2] += config.ground_margin_m
    box = o3d.geometry.AxisAlignedBoundingBox(lo - [0, 0, 1.0], hi + [0, 0, 1.0])
    result = structure.voxel_down_sample(config.resolution_m * 0.7)
    for pcd, mesh, res in large:
        if pcd is None:
            continue
        part = pcd.crop(box)
        # Only the upward faces of floors and slabs can be seen.
        up = np.flatnonzero(np.asarray(part.normals)[:, 2] > 0.5)
        result += part.select_by_index(up).voxel_down_sample(res * 0.7)
    points, normals = np.asarray(result.points), np.asarray(result.normals)
    if config.use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        # A name of this process's own: two workers building the same map must not share it.
        tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
        np.savez_compressed(tmp, points=points, normals=normals)
        os.replace(tmp, path)
    return PriorMap(points, normals, key)
