"""The prior HD point-cloud map: the world's static surfaces, sampled, cached on disk.

Seed 002 §3.2 builds its map with a mapping drive; a simulator knows the surfaces exactly, so
lbdrake samples them: every static perception geometry is meshed, points are drawn uniformly
over its area (one per ``resolution_m`` squared, Open3D, fixed seed), the ground only around the
structure, and the cloud is voxel-filtered. Maps are cached under ``$LBDRAKE_CACHE`` (default
``~/.cache/lbdrake/maps``), keyed by a hash of the geometry (mesh files' contents included), the
settings and the sampling code, so a world is sampled once; each file carries a checksum of its
points, checked on load: a file that fails it, or cannot be read, is rebuilt (one line on stderr).
"""

import dataclasses as dc
import functools
import hashlib
import inspect
import json
import os
import sys
import typing
from pathlib import Path

import numpy as np
from pydrake.geometry import Convex, GeometrySet, HalfSpace, Mesh, Role

from lbdrake.errors import ScenarioError
from lbdrake.geometry.scene_raycaster import shape_to_open3d
from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use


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
    points: np.ndarray  # (N, 3) world frame
    normals: np.ndarray  # (N, 3)
    key: str

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.points.min(axis=0), self.points.max(axis=0)

    def covers(self, xy, margin: float = 0.0) -> bool:
        lo, hi = self.bounds
        return bool(lo[0] - margin <= xy[0] <= hi[0] + margin and lo[1] - margin <= xy[1] <= hi[1] + margin)

    def cloud(self) -> "o3d.geometry.PointCloud":
        c = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
        c.normals = o3d.utility.Vector3dVector(self.normals)
        return c


def _cache_dir() -> Path:
    return Path(os.environ.get("LBDRAKE_CACHE", Path.home() / ".cache" / "lbdrake")) / "maps"


def _file_bytes(path: Path) -> bytes:
    """A mesh file's contents and, for glTF, those of the buffers it reads its vertices from."""
    try:
        data = path.read_bytes()
        if path.suffix.lower() != ".gltf":
            return data
        uris = [b.get("uri", "") for b in json.loads(data).get("buffers", [])]
        return data + b"".join((path.parent / u).read_bytes() for u in uris if u and not u.startswith("data:"))
    except (OSError, ValueError) as e:
        raise ValueError(f"cannot read mesh file '{path}': {e}") from None


def _shape_bytes(shape) -> bytes:
    """What a shape's surface depends on: its type and parameters, and a mesh's file contents
    (a mesh edited in place keeps its name)."""
    out = repr(shape).encode()
    if isinstance(shape, (Mesh, Convex)):
        source = shape.source()
        if source.is_path():
            out += hashlib.sha256(_file_bytes(Path(source.path()))).digest()
        else:
            mesh = source.in_memory()
            files: list[typing.Any] = [mesh.mesh_file] + [
                mesh.supporting_files[k] for k in sorted(mesh.supporting_files)
            ]
            out += b"".join(hashlib.sha256(f.contents()).digest() for f in files)
    return out


def _geometry_key(items, config: PriorMapConfig) -> str:
    h = hashlib.sha256()
    settings = {f.name: getattr(config, f.name) for f in dc.fields(config) if f.name != "use_cache"}
    h.update(f"{_code_key()} {sorted(settings.items())}".encode())
    for name, shape, X in items:
        h.update(name.encode())
        h.update(_shape_bytes(shape))
        h.update(np.round(X.GetAsMatrix4(), 6).tobytes())
    return h.hexdigest()[:24]


def _static_geometries(inspector, static_poses: dict) -> list:
    """(name, shape, X_WG) of every perception geometry fixed to the world, in id order."""
    world = inspector.world_frame_id()
    items = []
    for gid in sorted(
        inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), Role.kPerception),
        key=lambda g: g.get_value(),
    ):
        frame = inspector.GetFrameId(gid)
        if frame != world and frame not in static_poses:
            continue
        X_WF = static_poses.get(frame)
        X_WG = (X_WF @ inspector.GetPoseInFrame(gid)) if X_WF is not None else inspector.GetPoseInFrame(gid)
        items.append((inspector.GetName(gid), inspector.GetShape(gid), X_WG))
    return items


def prior_map_key(inspector, static_poses: dict, config: PriorMapConfig) -> str:
    """The cache key of the map ``build_prior_map`` makes of this world with these settings."""
    return _geometry_key(_static_geometries(inspector, static_poses), config)


def _digest(key: str, points: np.ndarray, normals: np.ndarray) -> str:
    h = hashlib.sha256(key.encode())
    for a in (points, normals):
        h.update(f"{a.dtype.str} {a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _load_cached(path: Path, key: str) -> PriorMap | None:
    """The cached map, if the file is there, readable and its checksum holds; else None (and one
    line on stderr when a file was there but could not be trusted)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as d:
            points, normals, stored_key, digest = d["points"], d["normals"], str(d["key"]), str(d["sha256"])
    except Exception as e:  # torn, garbled or foreign: whatever zip, zlib or numpy raise
        reason = f"unreadable ({type(e).__name__}: {e})"
    else:
        if stored_key != key:
            reason = f"written for key {stored_key!r}"
        elif not (points.ndim == 2 and points.shape[1:] == (3,) and normals.shape == points.shape):
            reason = f"points {points.shape} and normals {normals.shape} are not (N, 3)"
        elif _digest(key, points, normals) != digest:
            reason = "its checksum does not match its points"
        else:
            return PriorMap(points, normals, key)
    print(f"warning: prior map cache {path}: {reason}; rebuilding it", file=sys.stderr, flush=True)
    return None


def _save(path: Path, key: str, points: np.ndarray, normals: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # A name of this process's own: two workers building the same map must not share it.
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez_compressed(
        tmp, points=points, normals=normals, key=np.array(key), sha256=np.array(_digest(key, points, normals))
    )
    os.replace(tmp, path)


def build_prior_map(inspector, static_poses: dict, config: PriorMapConfig) -> PriorMap:
    """Samples every perception geometry fixed to the world (frames in ``static_poses``, or the
    world frame itself); from the cache when it holds a checked map for this key."""
    items = _static_geometries(inspector, static_poses)
    key = _geometry_key(items, config)
    path = _cache_dir() / f"{key}.npz"
    if config.use_cache and (cached := _load_cached(path, key)) is not None:
        return cached
    points, normals = _sample_map(items, config)
    if config.use_cache:
        _save(path, key, points, normals)
    return PriorMap(points, normals, key)


def _sample_map(items, config: PriorMapConfig) -> tuple[np.ndarray, np.ndarray]:
    """The map's points and normals: surface samples, the ground only around the structure."""
    o3d.utility.random.seed(0)
    small: list[tuple] = []
    large: list[tuple] = []
    for _name, shape, X in items:
        mesh = shape_to_open3d(shape)
        mesh.transform(X.GetAsMatrix4())
        mesh.compute_triangle_normals()
        area = mesh.get_surface_area()
        # The ground: a half-space, or a large thin slab whose top is at ground level.
        top = np.asarray(mesh.vertices)[:, 2].max()
        is_large = isinstance(shape, HalfSpace) or (
            area > config.ground_min_area_m2 and np.ptp(np.asarray(mesh.vertices)[:, 2]) <= 0.3 and top <= 0.05
        )
        res = config.ground_resolution_m if is_large else config.resolution_m
        n = max(10, int(area / res**2))
        if is_large and isinstance(shape, HalfSpace):
            n = 0  # sampled below, only where the structure is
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
    for pcd, _mesh, res in large:
        if pcd is None:
            continue
        part = pcd.crop(box)
        # Only the upward faces of floors and slabs can be seen.
        up = np.flatnonzero(np.asarray(part.normals)[:, 2] > 0.5)
        result += part.select_by_index(up).voxel_down_sample(res * 0.7)
    return (
        np.ascontiguousarray(result.points, dtype=np.float64),
        np.ascontiguousarray(result.normals, dtype=np.float64),
    )


@functools.cache
def _code_key() -> str:
    """The cache key follows the code that samples (and meshes) and the Open3D that runs it, so
    that no version number has to be bumped by hand when the sampling changes."""
    return hashlib.sha256(
        (inspect.getsource(_sample_map) + inspect.getsource(shape_to_open3d) + o3d.__version__).encode()
    ).hexdigest()[:16]
