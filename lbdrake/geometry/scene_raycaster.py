"""Ray casting against a SceneGraph scene with Open3D's RaycastingScene.

Drake has no ray-cast query, so lbdrake mirrors the scene's geometry into Open3D once, at build
time: everything fixed to the world goes into one static scene; each moving frame (a vehicle
body) gets a scene of its own in its frame coordinates. A cast transforms the rays into each
moving frame (rigid transforms keep the ray parameter t) and keeps the nearest hit, so moving
bodies cost a transform, never a rebuild.
"""

from __future__ import annotations

import dataclasses as dc
import os

import numba
import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    Convex,
    Cylinder,
    Ellipsoid,
    GeometrySet,
    HalfSpace,
    Mesh,
    Role,
    SceneGraphInspector,
    Sphere,
)
from pydrake.math import RigidTransform

from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use

# A half-space is mirrored as a square this wide (m); far beyond any sensor's range here.
_HALF_SPACE_EXTENT = 2000.0
DEFAULT_REFLECTIVITY = 0.5
# Every ray is independent, so ray casting may use all cores and stay deterministic (unlike
# registration, which runs on one thread; see estimation/scan_matcher.py). 0: Open3D's choice.
RAYCAST_THREADS = int(os.environ.get("LBDRAKE_RAYCAST_THREADS", "0"))


@dc.dataclass(frozen=True)
class GeometryInfo:
    geometry_id: object  # pydrake GeometryId
    frame_id: object  # pydrake FrameId
    name: str  # scoped geometry name, e.g. "rover::chassis"
    frame_name: str  # scoped frame (body) name, e.g. "rover::body"
    reflectivity: float  # lidar reflectivity in [0, 1]


@dc.dataclass
class RayHits:
    t_hit: np.ndarray  # (N,) float32 distance along the unit ray, inf where nothing was hit
    geometry: np.ndarray  # (N,) index into SceneRaycaster.geometries, -1 where no hit
    normal_W: np.ndarray  # (N, 3) float32 unit surface normal, world frame (0 where no hit)


def mesh_path(shape) -> str:
    """The file of a Mesh or Convex (Drake >= 1.26 keeps it in a MeshSource; older, filename())."""
    if hasattr(shape, "source"):
        source = shape.source()
        if source.is_path():
            return str(source.path())
        raise ValueError(f"{type(shape).__name__} from in-memory data: no file for Open3D to read")
    return shape.filename()


def shape_to_open3d(shape) -> o3d.geometry.TriangleMesh:
    """A triangle mesh of a Drake shape in the shape's own frame."""
    if isinstance(shape, Box):
        m = o3d.geometry.TriangleMesh.create_box(shape.width(), shape.depth(), shape.height())
        m.translate(-0.5 * np.array([shape.width(), shape.depth(), shape.height()]))
        return m
    if isinstance(shape, Cylinder):
        # 256 facets: the chord error of a 1 m radius stays below 0.1 mm.
        return o3d.geometry.TriangleMesh.create_cylinder(shape.radius(), shape.length(), 256)
    if isinstance(shape, Sphere):
        return o3d.geometry.TriangleMesh.create_sphere(shape.radius(), 64)
    if isinstance(shape, Ellipsoid):
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, 24)
        v = np.asarray(m.vertices) * np.array([shape.a(), shape.b(), shape.c()])
        m.vertices = o3d.utility.Vector3dVector(v)
        return m
    if isinstance(shape, Capsule):
        r, length = shape.radius(), shape.length()
        m = o3d.geometry.TriangleMesh.create_cylinder(r, length, 48)
        for z in (-0.5 * length, 0.5 * length):
            cap = o3d.geometry.TriangleMesh.create_sphere(r, 24)
            cap.translate([0.0, 0.0, z])
            m += cap
        return m
    if isinstance(shape, HalfSpace):
        e = _HALF_SPACE_EXTENT
        m = o3d.geometry.TriangleMesh()
        m.vertices = o3d.utility.Vector3dVector([[-e, -e, 0], [e, -e, 0], [e, e, 0], [-e, e, 0]])
        m.triangles = o3d.utility.Vector3iVector([[0, 1, 2], [0, 2, 3]])
        return m
    if isinstance(shape, (Mesh, Convex)):
        path = mesh_path(shape)
        m = o3d.io.read_triangle_mesh(path)
        if len(m.triangles) == 0:
            raise ValueError(f"cannot read a triangle mesh from '{path}'")
        scale = np.asarray(shape.scale3()) if hasattr(shape, "scale3") else shape.scale()
        m.vertices = o3d.utility.Vector3dVector(np.asarray(m.vertices) * scale)
        if isinstance(shape, Convex):
            m, _ = m.compute_convex_hull()
        return m
    raise ValueError(f"no ray-cast support for shape {type(shape).__name__}")


def _reflectivity(inspector: SceneGraphInspector, gid, role) -> float:
    props = inspector.GetPerceptionProperties(gid) if role == Role.kPerception else None
    if props is not None and props.HasProperty("lidar", "reflectivity"):
        return float(props.GetProperty("lidar", "reflectivity"))
    return DEFAULT_REFLECTIVITY


class SceneRaycaster:
    """Casts world-frame rays against a SceneGraph scene.

    ``static_poses`` maps each FrameId that never moves to its pose X_WF; every other frame with
    geometry of ``role`` is treated as moving and its pose must be given to ``cast``."""

    def __init__(self, inspector: SceneGraphInspector, static_poses: dict, role=Role.kPerception, exclude_frames=()):
        self.geometries: list[GeometryInfo] = []
        self._static = o3d.t.geometry.RaycastingScene()
        self._static_ids: dict[int, int] = {}  # open3d geometry id -> index into geometries
        self._dynamic: dict = {}  # frame_id -> (scene, {o3d id: index})
        exclude = set(exclude_frames)
        world = inspector.world_frame_id()
        vertices = {}
        all_ids = GeometrySet(inspector.GetAllGeometryIds())
        # Sorted so that the mirrored scene (and every hit index) is the same from run to run.
        for gid in sorted(inspector.GetGeometryIds(all_ids, role), key=lambda g: g.get_value()):
            frame = inspector.GetFrameId(gid)
            if frame in exclude:
                continue
            mesh = shape_to_open3d(inspector.GetShape(gid))
            X_FG = inspector.GetPoseInFrame(gid)
            idx = len(self.geometries)
            self.geometries.append(
                GeometryInfo(
                    geometry_id=gid,
                    frame_id=frame,
                    name=inspector.GetName(gid),
                    frame_name=inspector.GetName(frame),
                    reflectivity=_reflectivity(inspector, gid, role),
                )
            )
            if frame == world or frame in static_poses:
                X_WF = static_poses.get(frame, RigidTransform())
                mesh.transform((X_WF @ X_FG).GetAsMatrix4())
                o3d_id = self._static.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
                self._static_ids[o3d_id] = idx
            else:
                mesh.transform(X_FG.GetAsMatrix4())
                vertices.setdefault(frame, []).append(np.asarray(mesh.vertices))
                scene, ids = self._dynamic.setdefault(frame, (o3d.t.geometry.RaycastingScene(), {}))
                ids[scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))] = idx
        self._static_lut = _lookup(self._static_ids)
        self._dynamic_luts = {f: _lookup(ids) for f, (_, ids) in self._dynamic.items()}
        # Bounding sphere (centre in F, radius) of each moving frame's geometry.
        self._sphere = {}
        for frame, verts in vertices.items():
            v = np.concatenate(verts)
            c = 0.5 * (v.min(axis=0) + v.max(axis=0))
            self._sphere[frame] = (c, float(np.linalg.norm(v - c, axis=1).max()) + 1e-3)

    @property
    def dynamic_frames(self) -> list:
        return list(self._dynamic)

    def cast(self, origins_W: np.ndarray, directions_W: np.ndarray, X_WF: dict | None = None) -> RayHits:
        """Casts rays p = o + t d (d unit length, both (N, 3) or o (1, 3); world frame). ``X_WF``
        gives the current pose of every moving frame."""
        d = np.asarray(directions_W, dtype=np.float64).reshape(-1, 3)
        o = np.asarray(origins_W, dtype=np.float64).reshape(-1, 3)
        return self.cast_segments(o, d, np.array([0, len(d)]), [X_WF or {}])

    def cast_segments(
        self, origins_W: np.ndarray, directions_W: np.ndarray, seg_start: np.ndarray, X_WF_per_segment: list
    ) -> RayHits:
        """Casts rays in segments: rays seg_start[k]:seg_start[k+1] start at origins_W[k] and see
        the moving frames at X_WF_per_segment[k] (e.g. the slices of a spinning lidar, each cast
        from the sensor pose of its slice time). With a single segment, origins_W may also give
        one origin per ray. The static scene is cast once for all rays."""
        origins_W = np.asarray(origins_W, dtype=np.float32).reshape(-1, 3)
        rays = np.empty((len(directions_W), 6), dtype=np.float32)
        rays[:, 3:] = directions_W
        if len(seg_start) == 2 and len(origins_W) == len(rays):
            rays[:, :3] = origins_W
        else:
            for k, (lo, hi) in enumerate(zip(seg_start[:-1], seg_start[1:])):
                rays[lo:hi, :3] = origins_W[k]
        frames = {}
        for frame in self._dynamic:
            try:
                frames[frame] = np.array([X_WF[frame].GetAsMatrix4() for X_WF in X_WF_per_segment])
            except KeyError:
                raise KeyError(f"no pose given for moving frame {frame}") from None
        return self.cast_prepared(rays, seg_start, frames)

    def cast_prepared(self, rays: np.ndarray, seg_start: np.ndarray, X_WF: dict, segment_cones=None) -> RayHits:
        """cast_segments on a ready (N, 6) float32 [origin, direction] array, with each moving
        frame's poses as X_WF[frame] = (S, 4, 4) matrices, one per segment. ``segment_cones``
        = (axes_W (S, 3), half_angles (S,)) bounds each segment's directions, so that a moving
        body is only tested against the rays of segments that point at it."""
        res = self._static.cast_rays(o3d.core.Tensor.from_numpy(rays), nthreads=RAYCAST_THREADS)
        t = res["t_hit"].numpy()
        geometry = _geometry_index(t, res["geometry_ids"].numpy(), self._static_lut)
        normal = res["primitive_normals"].numpy()  # zeros where nothing was hit
        seg_start = np.asarray(seg_start, np.int64)
        axes, half = segment_cones if segment_cones is not None else (np.zeros((0, 3)), np.zeros(0))
        axes, half = np.asarray(axes, np.float64), np.asarray(half, np.float64)
        for frame, (scene, _) in self._dynamic.items():
            if frame not in X_WF:
                raise KeyError(f"no pose given for moving frame {frame}")
            M = np.ascontiguousarray(X_WF[frame], dtype=np.float64)
            centre_F, radius = self._sphere[frame]
            # Only rays that pass the frame's bounding sphere ahead of their static hit can hit
            # it (and with cones, only rays of segments pointing at it); those are cast in the
            # frame's coordinates.
            idx, seg_of, rays_F = _rays_into_frame(
                rays,
                seg_start,
                M,
                centre_F,
                np.float32(radius),
                np.float32(radius * radius),
                t,
                axes,
                half,
                segment_cones is not None,
            )
            if not len(idx):
                continue
            hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays_F), nthreads=RAYCAST_THREADS)
            _merge_frame_hits(
                idx,
                seg_of,
                M,
                hit["t_hit"].numpy(),
                hit["geometry_ids"].numpy(),
                hit["primitive_normals"].numpy(),
                self._dynamic_luts[frame],
                t,
                geometry,
                normal,
            )
        return RayHits(t_hit=t, geometry=geometry, normal_W=normal)


def _lookup(ids: dict[int, int]) -> np.ndarray:
    lut = np.full(max(ids, default=0) + 1, -1, dtype=np.int64)
    for k, v in ids.items():
        lut[k] = v
    return lut


@numba.njit(cache=True)
def _geometry_index(t, o3d_ids, lut):
    """Index into SceneRaycaster.geometries of each hit, -1 where the ray hit nothing."""
    out = np.empty(len(t), np.int64)
    last = len(lut) - 1
    for i in range(len(t)):
        out[i] = lut[min(o3d_ids[i], last)] if np.isfinite(t[i]) else -1
    return out


@numba.njit(cache=True)
def _rays_into_frame(rays, seg_start, M, centre_F, radius, r2, t, axes, half, use_cones):
    """The rays whose line passes within ``radius`` of the frame's sphere centre, not behind the
    origin and not beyond their hit so far ``t``: their indices, their segments and the rays in
    frame F (M[k] = X_WF of segment k). With ``use_cones``, a segment is skipped whole when the
    sphere lies outside the cone around ``axes[k]`` (half-angle ``half[k]``) from its first
    ray's origin, widened by the sphere's angular radius and 1 mrad. Each product and sum in
    float32 in the order numpy's einsum takes them; ``r2`` is radius squared in float64, then
    rounded."""
    total = 0
    for k in range(len(M)):
        total += seg_start[k + 1] - seg_start[k]
    idx = np.empty(total, np.int64)
    seg_of = np.empty(total, np.int64)
    out = np.empty((total, 6), np.float32)
    n = 0
    c = np.empty(3, np.float32)
    R_FW = np.empty((3, 3), np.float32)
    p_WF = np.empty(3, np.float32)
    for k in range(len(M)):
        lo, hi = seg_start[k], seg_start[k + 1]
        if lo == hi:
            continue
        for a in range(3):
            c[a] = np.float32(
                M[k, a, 0] * centre_F[0] + M[k, a, 1] * centre_F[1] + M[k, a, 2] * centre_F[2] + M[k, a, 3]
            )
            p_WF[a] = np.float32(M[k, a, 3])
            for b in range(3):
                R_FW[a, b] = np.float32(M[k, b, a])
        if use_cones:
            w0 = np.float64(c[0]) - np.float64(rays[lo, 0])
            w1 = np.float64(c[1]) - np.float64(rays[lo, 1])
            w2 = np.float64(c[2]) - np.float64(rays[lo, 2])
            dist = np.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
            if dist > radius:
                cos_a = (w0 * axes[k, 0] + w1 * axes[k, 1] + w2 * axes[k, 2]) / dist
                spread = np.arcsin(min(radius / dist, 1.0))
                if np.arccos(min(max(cos_a, -1.0), 1.0)) > half[k] + spread + 1e-3:
                    continue
        for i in range(lo, hi):
            w0, w1, w2 = c[0] - rays[i, 0], c[1] - rays[i, 1], c[2] - rays[i, 2]
            tc = w0 * rays[i, 3] + w1 * rays[i, 4] + w2 * rays[i, 5]
            if not (w0 * w0 + w1 * w1 + w2 * w2 - tc * tc <= r2 and tc >= -radius and tc - radius < t[i]):
                continue
            v0, v1, v2 = rays[i, 0] - p_WF[0], rays[i, 1] - p_WF[1], rays[i, 2] - p_WF[2]
            for a in range(3):
                out[n, a] = R_FW[a, 0] * v0 + R_FW[a, 1] * v1 + R_FW[a, 2] * v2
                out[n, 3 + a] = R_FW[a, 0] * rays[i, 3] + R_FW[a, 1] * rays[i, 4] + R_FW[a, 2] * rays[i, 5]
            idx[n] = i
            seg_of[n] = k
            n += 1
    return idx[:n], seg_of[:n], out[:n]


@numba.njit(cache=True)
def _merge_frame_hits(idx, seg_of, M, t_F, o3d_ids, normal_F, lut, t, geometry, normal_W):
    """Keeps the frame's hit where it is nearer than the hit so far (in place), its normal
    rotated back into the world frame."""
    last = len(lut) - 1
    for j in range(len(idx)):
        i = idx[j]
        if not t_F[j] < t[i]:
            continue
        k = seg_of[j]
        t[i] = t_F[j]
        geometry[i] = lut[min(o3d_ids[j], last)]
        for a in range(3):
            normal_W[i, a] = (
                np.float32(M[k, a, 0]) * normal_F[j, 0]
                + np.float32(M[k, a, 1]) * normal_F[j, 1]
                + np.float32(M[k, a, 2]) * normal_F[j, 2]
            )
