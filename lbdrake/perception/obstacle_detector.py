"""Lidar obstacle detection: ground removal, Euclidean clustering, one obstacle per cluster.

Pipeline per scan: points to the vehicle body frame (mount X_BS) -> drop the rover's own
footprint, points beyond ``max_range_m`` and the ground (a height cut, or a RANSAC plane with
Open3D ``segment_plane``) -> voxel downsampling -> Euclidean clustering (DBSCAN, perception/euclidean_clusters.py) ->
per cluster: point count, rings, centroid and oriented footprint (L-shape fit) in the world
frame, placed with the vehicle pose at the scan's capture time (its end, where a deskewed scan's
sensor frame is): the ``ego_state`` estimate at the processing tick, taken back along its own
twist. Clusters with fewer than ``min_points``
points or ``min_rings`` rings are dropped (a few points on one ring look like curbs and clutter;
seed 003 §2.1.2).

Structure (walls) is decided on lidar evidence only: a cluster whose lidar points span more than
``max_cluster_extent_m`` (between the ``extent_percentile`` percentiles along its principal axes,
so that a few outliers do not stretch an object into a wall) is split into grid cells and
reported as static obstacles with ids fixed to their cell; stereo points alone never make
structure (a cell of stereo points only is an object). The rest are tracked (constant-velocity
Kalman filters) so that obstacles keep ids and get velocities; a cluster that lies on a static
surface (along the line of a wall cell of the same scan, or on the prior structure) is a part of
that surface whose visible extent slides with the viewpoint, and its tracker update says so
(tracking.py: it never becomes a moving track along the surface). The prior structure is the
prior map's points, given to the detector (``prior_structure``) when there is one.

Each scan's result is released at its capture time + ``processing_latency_s`` through a
latency queue (latency_queue.py): a lidar faster than the processing latency gets every scan
through, in order; the ``obstacles`` output is the newest released result.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem
from scipy.spatial import cKDTree

from lbdrake.errors import ScenarioError
from lbdrake.geometry.open3d_threads import one_thread
from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use
from lbdrake.messages import STEREO_RING_OFFSET, LidarScan, Obstacle, ObstacleList
from lbdrake.perception import tracking
from lbdrake.perception.euclidean_clusters import cluster_labels
from lbdrake.perception.latency_queue import LatencyQueue, QueueStats

_STRUCTURE_ID_BASE = 1_000_000
_TRACK_ID_BASE = 100_000


@dc.dataclass
class ObstacleDetectorConfig:
    ground_removal: str = "height"  # "height" or "ransac"
    # Points lower than this above the ground are ground (the oracle's detector uses the same).
    ground_clearance_m: float = 0.1
    ransac_distance_m: float = 0.05
    max_range_m: float = 40.0
    voxel_size_m: float = 0.1
    cluster_eps_m: float = 0.3
    min_points: int = 5
    min_rings: int = 3
    # Stereo points (ring >= STEREO_RING_OFFSET, see messages.py) have no rings: a cluster with this
    # many of them counts as detected too.
    min_stereo_points: int = 15
    # Without a prior map, a cluster whose robust span exceeds this is structure (wall cells),
    # below it an object that is tracked: a wall seen at a grazing angle must not slide along as a
    # moving track, at the price that a car longer than this is wall cells too.
    max_cluster_extent_m: float = 2.0
    # With a prior map, structure is what lies on the map's surfaces (or spans more than this,
    # the largest vehicle): a crossing car up to 5 m long is an object that is predicted to move.
    max_object_extent_m: float = 5.0
    # The extent of a cluster's lidar points is measured between this percentile and 100 minus it.
    extent_percentile: float = 2.0
    structure_cell_m: float = 1.0
    # A cluster lies on a static surface when this fraction of its points is within
    # surface_tolerance_m of it: of the line of a straight wall cell of the same scan whose
    # centre is within surface_reach_m, or of the prior structure's points.
    surface_tolerance_m: float = 0.15
    surface_reach_m: float = 3.0
    surface_fraction: float = 0.8
    # Half extents of the box around the body origin whose points are the rover itself.
    self_box_half_m: list[float] = dc.field(default_factory=lambda: [0.35, 0.28])
    # Detection + tracking time after the scan ends.
    processing_latency_s: float = 0.1
    # Scans in processing at most (0: no limit); a scan that finds the queue full is dropped and
    # counted (``queue_stats`` output).
    max_queue_length: int = 0
    # Cluster centroids of partly seen objects wander by ~0.1-0.3 m from scan to scan (the lidar
    # and stereo see different faces): a looser measurement model keeps their velocities calm. A
    # velocity is trusted once it has predicted one more detection than the two that gave it.
    tracker: tracking.TrackerConfig = dc.field(
        default_factory=lambda: tracking.TrackerConfig(measurement_sigma_m=0.15, velocity_checks=1)
    )

    def validate(self, prefix: str) -> None:
        if self.ground_removal not in ("height", "ransac"):
            raise ScenarioError(f"field '{prefix}.ground_removal': 'height' or 'ransac', got '{self.ground_removal}'")
        for name in (
            "max_range_m",
            "voxel_size_m",
            "cluster_eps_m",
            "max_cluster_extent_m",
            "max_object_extent_m",
            "structure_cell_m",
            "ransac_distance_m",
            "surface_tolerance_m",
        ):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0")
        for name in ("min_points", "min_rings"):
            if getattr(self, name) < 1:
                raise ScenarioError(f"field '{prefix}.{name}': must be >= 1")
        if not 0 <= self.extent_percentile < 50 or not 0 < self.surface_fraction <= 1:
            raise ScenarioError(f"field '{prefix}': extent_percentile in [0, 50), surface_fraction in (0, 1]")
        self.tracker.validate(f"{prefix}.tracker")
        if (
            self.processing_latency_s < 0
            or self.ground_clearance_m < 0
            or self.max_queue_length < 0
            or self.surface_reach_m < 0
        ):
            raise ScenarioError(f"field '{prefix}': latencies, clearances, reaches and queue lengths must be >= 0")


@dc.dataclass(frozen=True)
class Cluster:
    p_W: tuple  # footprint centre
    yaw: float
    half_extents: tuple
    centroid_W: tuple  # 3-D centroid
    points: int
    rings: int
    height_m: float
    structure: bool = False  # a cell of a cluster too large to be an object (a wall)
    z_min: float = 0.0
    # A structure cell's points on the ground: their principal direction and the RMS distance
    # from the line through their centroid along it (a straight wall: ~the range noise).
    line_dir: tuple | None = None
    line_rms_m: float = math.inf
    # An object lying on a static surface: that surface's direction on the ground.
    surface_dir: tuple | None = None


class PriorStructure:
    """Static surfaces known before the run (the prior map's points above the ground cut), for
    asking whether a cluster lies on one and along which direction."""

    def __init__(self, points_W: np.ndarray, ground_clearance_m: float):
        p = np.asarray(points_W, float).reshape(-1, 3)
        self.xy = p[p[:, 2] >= ground_clearance_m, :2]
        # Asked about a few clusters every scan, of a map of ~10^4-10^5 points: the points sorted
        # by x (a cluster's box is a slice of them) and a k-d tree (its points' nearest distances).
        self._by_x = np.argsort(self.xy[:, 0], kind="stable")
        self._x_sorted = self.xy[self._by_x, 0]
        self._tree = cKDTree(self.xy) if len(self.xy) else None

    def direction_on(self, xy: np.ndarray, tolerance_m: float, fraction: float) -> tuple | None:
        """The principal direction of the prior surface under the points ``xy`` if at least
        ``fraction`` of them lie within ``tolerance_m`` of it, else None."""
        lo, hi = xy.min(axis=0) - tolerance_m, xy.max(axis=0) + tolerance_m
        # The map's points in the box [lo, hi], in the map's order.
        a, b = np.searchsorted(self._x_sorted, lo[0], "left"), np.searchsorted(self._x_sorted, hi[0], "right")
        idx = self._by_x[a:b]
        y = self.xy[idx, 1]
        near = self.xy[np.sort(idx[(y >= lo[1]) & (y <= hi[1])])]
        if len(near) < 2:
            return None
        if len(xy) > 200:  # the fraction needs a sample, not every point
            xy = xy[np.linspace(0, len(xy) - 1, 200).astype(int)]
        # A point within the tolerance of a map point is within it of one in the box: the
        # whole map's nearest distances give the same test.
        d, _ = self._tree.query(xy)
        if np.mean(d <= tolerance_m) < fraction:
            return None
        return _principal_axis(near)[0]


def _principal_axis(xy: np.ndarray) -> tuple[tuple, float]:
    """(unit direction of largest spread, RMS distance across it) of 2-D points."""
    q = xy - xy.mean(axis=0)
    w, V = np.linalg.eigh(q.T @ q / max(len(q), 1))
    u = V[:, 1]
    return (float(u[0]), float(u[1])), float(math.sqrt(max(w[0], 0.0)))


def _remove_ground_and_self(p: np.ndarray, rings: np.ndarray, config: ObstacleDetectorConfig):
    r_xy = np.hypot(p[:, 0], p[:, 1])
    sx, sy = config.self_box_half_m
    keep = (r_xy <= config.max_range_m) & ~((np.abs(p[:, 0]) <= sx) & (np.abs(p[:, 1]) <= sy))
    if config.ground_removal == "height":
        keep &= p[:, 2] >= config.ground_clearance_m
        return p[keep], rings[keep]
    p, rings = p[keep], rings[keep]
    if len(p) > 3:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
        plane, inliers = cloud.segment_plane(config.ransac_distance_m, 3, 100, probability=0.99999999)
        if abs(plane[2]) > 0.9:  # a horizontal plane: the ground
            mask = np.ones(len(p), bool)
            mask[inliers] = False
            n = np.asarray(plane[:3]) / np.linalg.norm(plane[:3]) * np.sign(plane[2])
            height = p @ n + plane[3] * np.sign(plane[2]) / np.linalg.norm(plane[:3])
            mask &= height >= config.ground_clearance_m
            p, rings = p[mask], rings[mask]
    return p, rings


def segment(
    points_B: np.ndarray,
    rings: np.ndarray,
    X_WB: RigidTransform,
    config: ObstacleDetectorConfig,
    prior: PriorStructure | None = None,
) -> list[Cluster]:
    """Clusters of one scan's points (body frame) in the world frame; objects that lie on a
    static surface (a wall cell of this scan, or ``prior``) carry its direction."""
    if len(points_B) == 0:
        return []
    p, rings = _remove_ground_and_self(points_B, rings, config)
    if len(p) < config.min_points:
        return []
    # DBSCAN on one point per voxel; every point then takes its voxel's label.
    first, inv = _voxels(_cell_keys(p, config.voxel_size_m))
    labels = cluster_labels(p[first], config.cluster_eps_m)  # DBSCAN, 2 points to a core
    full_label = labels[inv]
    R = X_WB.rotation().matrix()
    found = []
    for idx, lidar_rings in _clusters_kept(full_label, rings, config):
        found.extend(_footprints(p[idx] @ R.T + X_WB.translation(), rings[idx], lidar_rings, config, prior))
    cells = [c for c, _ in found if c.structure]
    return [c if c.structure else dc.replace(c, surface_dir=_surface_dir(xy, cells, prior, config)) for c, xy in found]


def _clusters_kept(label: np.ndarray, rings: np.ndarray, config: ObstacleDetectorConfig):
    """(point indices in ascending order, lidar rings) of each cluster (label >= 0; -1 is noise)
    with enough points and enough lidar rings or stereo points, in label order. Counted for all
    clusters at once: a scan has dozens of clusters, and a mask over every point per cluster
    cost more than the clusters' own work."""
    n_labels = int(label.max()) + 1 if len(label) else 0
    if n_labels <= 0:
        return
    order = np.argsort(label, kind="stable")  # ascending indices within a label
    bounds = np.searchsorted(label[order], np.arange(n_labels + 1))
    clustered = label >= 0
    lidar = clustered & (rings < STEREO_RING_OFFSET)
    stereo_points = np.bincount(label[clustered & ~lidar], minlength=n_labels)
    label_ring = np.unique(label[lidar].astype(np.int64) * STEREO_RING_OFFSET + rings[lidar])
    lidar_rings = np.bincount(label_ring // STEREO_RING_OFFSET, minlength=n_labels)
    keep = (np.diff(bounds) >= config.min_points) & (
        (lidar_rings >= config.min_rings) | (stereo_points >= config.min_stereo_points)
    )
    for lab in np.flatnonzero(keep):
        yield order[bounds[lab] : bounds[lab + 1]], int(lidar_rings[lab])


def _surface_dir(
    xy: np.ndarray, cells: list[Cluster], prior: PriorStructure | None, config: ObstacleDetectorConfig
) -> tuple | None:
    """The direction of the static surface the object's points ``xy`` lie on, or None: the line
    of a straight wall cell of the same scan within reach, else the prior structure."""
    tol, centre = config.surface_tolerance_m, xy.mean(axis=0)
    for c in cells:
        if c.line_dir is None or c.line_rms_m > tol / 2 or math.dist(c.centroid_W[:2], centre) > config.surface_reach_m:
            continue
        normal = np.array([-c.line_dir[1], c.line_dir[0]])
        across = np.abs((xy - np.asarray(c.centroid_W[:2])) @ normal)
        if np.mean(across <= tol) >= config.surface_fraction:
            return c.line_dir
    if prior is not None:
        return prior.direction_on(xy, tol, config.surface_fraction)
    return None


def l_shape_footprint(xy: np.ndarray, step_deg: float = 0.5, trim: float = 1.0) -> tuple:
    """Oriented footprint (centre, yaw, half extents) of an object seen from one side, by
    L-shape fitting with the variance criterion (Zhang et al., IV 2017): the box orientation for
    which the points split into two edge sets of least spread. A seen face's edge is the median
    of its points, the others the ``trim`` / 100 - ``trim`` percentiles, so range noise does not
    inflate or shift the box. (A minimum-area
    rectangle cannot tell an L of two box faces from a diagonal rectangle of the same area.)"""
    if len(xy) < 3:
        c = xy.mean(axis=0)
        return (float(c[0]), float(c[1])), 0.0, (0.05, 0.05)
    theta = np.radians(np.arange(0.0, 90.0, step_deg))
    e1 = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    e2 = np.stack([-e1[:, 1], e1[:, 0]], axis=1)
    c1, c2 = xy @ e1.T, xy @ e2.T  # (N, A)
    lo1, hi1 = np.percentile(c1, [trim, 100 - trim], axis=0)
    lo2, hi2 = np.percentile(c2, [trim, 100 - trim], axis=0)
    # Distance of each point to the nearer of the two edges on each axis.
    d1 = np.minimum(hi1 - c1, c1 - lo1)
    d2 = np.minimum(hi2 - c2, c2 - lo2)
    on1 = d1 < d2
    n1 = np.maximum(on1.sum(axis=0), 1)
    n2 = np.maximum((~on1).sum(axis=0), 1)

    def var(d, m, n):
        mean = np.where(m, d, 0.0).sum(axis=0) / n
        return np.where(m, (d - mean) ** 2, 0.0).sum(axis=0) / n

    cost = var(d1, on1, n1) + var(d2, ~on1, n2)
    k = int(np.argmin(cost))
    u, v = e1[k], e2[k]
    edges = [[lo1[k], hi1[k]], [lo2[k], hi2[k]]]
    # A seen face is a noisy line: put its edge at the median of the points on it. Only a face:
    # when one straight side is all that is seen, the points "on" the other axis's edges are
    # that side's two ends, spread along it, and their median would cut the side in half.
    for axis, (c, on) in enumerate(((c1[:, k], on1[:, k]), (c2[:, k], ~on1[:, k]))):
        lo, hi = edges[axis]
        if on.sum() >= 3:
            face = c[on]
            q25, q75 = np.percentile(face, [25, 75])
            if q75 - q25 > 0.25 * (hi - lo):
                continue
            side = 0 if abs(np.median(face) - lo) < abs(np.median(face) - hi) else 1
            edges[axis][side] = float(np.median(face))
    (lo_1, hi_1), (lo_2, hi_2) = edges
    centre = u * (lo_1 + hi_1) / 2 + v * (lo_2 + hi_2) / 2
    half = (max(hi_1 - lo_1, 0.05) / 2, max(hi_2 - lo_2, 0.05) / 2)
    yaw = float(theta[k])
    if half[1] > half[0]:
        half, yaw = (half[1], half[0]), yaw + math.pi / 2
    return (float(centre[0]), float(centre[1])), yaw, half


def robust_box(xy: np.ndarray, percentile: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(principal axes as rows, low and high edges along them) of 2-D points, the edges at
    ``percentile`` and 100 - ``percentile``: the span of the bulk of the points."""
    u, _ = _principal_axis(xy)
    axes = np.array([u, (-u[1], u[0])])
    c = xy @ axes.T
    lo, hi = np.percentile(c, [percentile, 100 - percentile], axis=0)
    return axes, lo, hi


def is_structure(lidar_xy: np.ndarray, config: ObstacleDetectorConfig, prior: PriorStructure | None = None) -> bool:
    """A wall rather than an object: enough lidar points (stereo points, and a few outliers of
    any sensor, do not count) whose robust span exceeds the largest object -- without a prior
    map ``max_cluster_extent_m``; with one, ``max_object_extent_m`` unless they lie on the map's
    surfaces."""
    if len(lidar_xy) < config.min_points:
        return False
    _, lo, hi = robust_box(lidar_xy, config.extent_percentile)
    span = float(np.max(hi - lo))
    if prior is None:
        return span > config.max_cluster_extent_m
    if span > config.max_object_extent_m:
        return True
    return (
        span > config.max_cluster_extent_m
        and prior.direction_on(lidar_xy, config.surface_tolerance_m, config.surface_fraction) is not None
    )


def _footprints(
    pw: np.ndarray, rings: np.ndarray, lidar_rings: int, config, prior: PriorStructure | None = None
) -> list[tuple[Cluster, np.ndarray]]:
    """One object, or the structure cells of a wall, of a cluster's world points ``pw``; each
    with the ground points it was made of."""
    lidar = rings < STEREO_RING_OFFSET
    if not is_structure(pw[lidar, :2], config, prior):
        return [_object(pw, lidar_rings, config)]
    return _structure_cells(pw, lidar, lidar_rings, config)


def _structure_cells(pw: np.ndarray, lidar: np.ndarray, lidar_rings: int, config) -> list[tuple[Cluster, np.ndarray]]:
    """A wall's static footprints: one per occupied grid cell with lidar returns in it (a cell of
    stereo points alone is an object), each with its points' box, centroid, heights and the
    principal direction of its ground points. The cells' sums in one pass (a wall has ~100 cells
    a scan; per cell, numpy's fixed cost was most of the detector's time)."""
    keys = _cell_keys(pw[:, :2], config.structure_cell_m)
    order = np.argsort(keys, kind="stable")
    q = pw[order]
    starts = np.concatenate([[0], np.flatnonzero(np.diff(keys[order])) + 1])
    n = np.diff(np.append(starts, len(q)))
    has_lidar = np.logical_or.reduceat(lidar[order], starts)
    lo, hi = np.minimum.reduceat(q, starts), np.maximum.reduceat(q, starts)
    mean = np.add.reduceat(q, starts) / n[:, None]
    d = q[:, :2] - np.repeat(mean[:, :2], n, axis=0)
    sxx, sxy, syy = (
        np.add.reduceat(a * b, starts) / n for a, b in ((d[:, 0], d[:, 0]), (d[:, 0], d[:, 1]), (d[:, 1], d[:, 1]))
    )
    w, V = np.linalg.eigh(np.stack([sxx, sxy, sxy, syy], axis=1).reshape(-1, 2, 2))
    # Per cell as Python numbers, converted at once.
    centre = (0.5 * (lo[:, :2] + hi[:, :2])).tolist()
    half = np.maximum(0.5 * (hi[:, :2] - lo[:, :2]), 0.05).tolist()
    line_dir = V[:, :, 1].tolist()  # the larger eigenvalue's eigenvector
    rms = np.sqrt(np.maximum(w[:, 0], 0.0)).tolist()
    top, bottom, centroid = hi[:, 2].tolist(), lo[:, 2].tolist(), mean.tolist()
    out = []
    for g, (a, m) in enumerate(zip(starts.tolist(), n.tolist(), strict=True)):
        cell = q[a : a + m]
        if not has_lidar[g]:
            out.append(_object(cell, lidar_rings, config))  # stereo alone makes no wall
            continue
        cluster = Cluster(
            tuple(centre[g]),
            0.0,
            tuple(half[g]),
            tuple(centroid[g]),
            m,
            lidar_rings,
            top[g],
            structure=True,
            z_min=bottom[g],
            line_dir=tuple(line_dir[g]) if m >= config.min_points else None,
            line_rms_m=rms[g],
        )
        out.append((cluster, cell[:, :2]))
    return out


def _object(pw: np.ndarray, rings: int, config) -> tuple[Cluster, np.ndarray]:
    """The footprint of the bulk of an object's points: those beyond its robust box (by more
    than a voxel) are outliers (stereo mismatches), left out of the footprint and centroid."""
    axes, lo, hi = robust_box(pw[:, :2], config.extent_percentile)
    c = pw[:, :2] @ axes.T
    inliers = np.all((c >= lo - config.voxel_size_m) & (c <= hi + config.voxel_size_m), axis=1)
    q = pw[inliers] if np.count_nonzero(inliers) >= 3 else pw
    xy = q[:, :2]
    if len(xy) > 400:  # the fit needs the shape, not every point
        xy = xy[np.linspace(0, len(xy) - 1, 400).astype(int)]
    centre, yaw, half = l_shape_footprint(xy)
    return (
        Cluster(
            centre, yaw, half, tuple(q.mean(axis=0)), len(pw), rings, float(q[:, 2].max()), z_min=float(q[:, 2].min())
        ),
        q[:, :2],
    )


def _voxels(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(each occupied cell's first point, each point's cell), the cells in key order: what
    ``np.unique(keys, return_index=True, return_inverse=True)`` returns, from numpy's default
    sort, which is faster than the stable one np.unique uses (a cell's first point is then its
    smallest index)."""
    order = np.argsort(keys)
    sorted_keys = keys[order]
    new_cell = np.empty(len(keys), bool)
    new_cell[:1] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new_cell[1:])
    first = np.minimum.reduceat(order, np.flatnonzero(new_cell)) if len(keys) else order
    inv = np.empty(len(keys), np.intp)
    inv[order] = np.cumsum(new_cell) - 1
    return first, inv


def _cell_keys(p: np.ndarray, cell: float) -> np.ndarray:
    """One int64 per point naming its grid cell (2-D or 3-D), for fast grouping."""
    k = np.floor(p / cell).astype(np.int64) + (1 << 20)
    out = k[:, 0]
    for j in range(1, p.shape[1]):
        out = (out << 21) | k[:, j]
    return out


def structure_id(p_W, cell: float) -> int:
    ix, iy = int(math.floor(p_W[0] / cell)), int(math.floor(p_W[1] / cell))
    return _STRUCTURE_ID_BASE + ((ix + 5000) * 10000 + (iy + 5000))


def body_pose_at(ego_state, dt: float) -> RigidTransform:
    """X_WB of a planar vehicle ``dt`` seconds after (dt < 0: before) its state [x, y, yaw,
    vx_W, vy_W, yaw_rate], moving on with its twist (body-frame velocity and yaw rate) held
    constant: along a circular arc, or a line when it does not turn."""
    x, y, yaw, vx, vy, wz = (float(v) for v in ego_state)
    c, s = math.cos(yaw), math.sin(yaw)
    v_B = np.array([c * vx + s * vy, -s * vx + c * vy])
    turn = wz * dt
    if abs(turn) < 1e-9:
        d_B = v_B * dt
    else:
        # The integral of R(w tau) v_B over tau in [0, dt].
        sn, cs = math.sin(turn), math.cos(turn)
        d_B = np.array([sn * v_B[0] - (1 - cs) * v_B[1], (1 - cs) * v_B[0] + sn * v_B[1]]) / wz
    d_W = np.array([c * d_B[0] - s * d_B[1], s * d_B[0] + c * d_B[1]])
    return RigidTransform(RotationMatrix.MakeZRotation(yaw + turn), [x + d_W[0], y + d_W[1], 0.0])


class ObstacleDetector(LeafSystem):
    """Inputs: ``scan`` (LidarScan; raw or deskewed), ``ego_state`` [x, y, yaw, vx, vy,
    yaw_rate] (estimate). Outputs: ``obstacles`` (ObstacleList, world frame, source "lidar"),
    ``queue_stats`` (QueueStats: scans waiting, released, dropped).

    ``prior_structure`` (N, 3 world points of the static surfaces, the prior map) lets a cluster
    on a mapped surface be known as such; without it only the same scan's walls say so."""

    def __init__(
        self,
        config: ObstacleDetectorConfig,
        X_BS: RigidTransform,
        rate_hz: float,
        name: str = "obstacle_detector",
        prior_structure: np.ndarray | None = None,
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._X_BS = X_BS
        self._prior = None
        if prior_structure is not None:
            self.set_prior_structure(prior_structure)
        self._scan = self.DeclareAbstractInputPort("scan", AbstractValue.Make(LidarScan.empty()))
        self._ego = self.DeclareVectorInputPort("ego_state", 6)
        # State: (last processed scan stamp, tracker, the latency queue of results).
        queue = LatencyQueue(config.processing_latency_s, config.max_queue_length)
        self._state = self.DeclareAbstractState(AbstractValue.Make(_DetectorState(queue=queue)))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        ticket = {self.xa_ticket(), self.time_ticket()}
        self.DeclareAbstractOutputPort(
            "obstacles", lambda: AbstractValue.Make(ObstacleList()), self._calc, prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "queue_stats", len(QueueStats.get_fields()), self._calc_stats, prerequisites_of_calc=ticket
        )

    def set_prior_structure(self, points_W: np.ndarray) -> None:
        """The static surfaces known beforehand (configuration: set before simulating)."""
        self._prior = PriorStructure(points_W, self._config.ground_clearance_m)

    def detect(self, scan: LidarScan, X_WB: RigidTransform) -> list[Cluster]:
        points_B = scan.xyz.astype(float) @ self._X_BS.rotation().matrix().T + self._X_BS.translation()
        with one_thread():
            return segment(points_B, scan.ring, X_WB, self._config, self._prior)

    def _update(self, context, state):
        slot = state.get_mutable_abstract_state(self._state)
        old: _DetectorState = slot.get_value()
        t = context.get_time()
        queue = old.queue.advance(t)
        scan = self._scan.Eval(context)
        if len(scan) == 0 or scan.stamp == old.last_stamp:
            slot.set_value(dc.replace(old, queue=queue))
            return
        # The deskewed points are in the sensor frame at the scan's end: place them with the
        # vehicle pose then, not at this (later) tick.
        t_scan = scan.stamp + scan.period_s
        clusters = self.detect(scan, body_pose_at(self._ego.Eval(context), t_scan - t))
        tracker, result = self._obstacles(old.tracker, clusters, t_scan)
        slot.set_value(
            _DetectorState(
                last_stamp=scan.stamp, tracker=tracker, queue=queue.push(result, capture_s=t_scan, produced_s=t)
            )
        )

    def _obstacles(self, tracker_state, clusters: list[Cluster], t_scan: float):
        """(tracker state, ObstacleList) of one scan's clusters: walls as static cells, the
        rest through the tracker."""
        cfg = self._config
        tracker = tracking.step(tracker_state, [c for c in clusters if not c.structure], t_scan, cfg.tracker)
        obstacles = [
            Obstacle(
                id=structure_id(c.p_W, cfg.structure_cell_m),
                name="",
                source="lidar",
                stamp=t_scan,
                p_W=c.p_W,
                yaw=c.yaw,
                half_extents=c.half_extents,
                static=True,
                z_range=(c.z_min, c.height_m),
            )
            for c in clusters
            if c.structure
        ]
        for tr in tracker.tracks:
            if tr.last_update != t_scan:
                continue  # coasting tracks are the controller's memory to keep
            known = tracking.velocity_trusted(tr, cfg.tracker)
            obstacles.append(
                Obstacle(
                    id=_TRACK_ID_BASE + tr.id,
                    name="",
                    source="lidar",
                    stamp=t_scan,
                    p_W=(float(tr.x[0]), float(tr.x[1])),
                    yaw=tr.yaw,
                    half_extents=tr.half_extents,
                    v_W=(float(tr.x[2]), float(tr.x[3])) if known else (0.0, 0.0),
                    velocity_known=known,
                    z_range=tr.z_range,
                    position_sigma=tr.position_sigma,
                    velocity_sigma=tr.velocity_sigma,
                )
            )
        return tracker, ObstacleList(tuple(obstacles))

    def _calc(self, context, output):
        s: _DetectorState = context.get_abstract_state(self._state).get_value()
        output.set_value(s.queue.output(context.get_time(), ObstacleList()))

    def _calc_stats(self, context, output):
        s: _DetectorState = context.get_abstract_state(self._state).get_value()
        output.SetFromVector(s.queue.stats(context.get_time())[:])


@dc.dataclass(frozen=True)
class _DetectorState:
    last_stamp: float = -1.0
    tracker: tracking.TrackerState = tracking.TrackerState()
    queue: LatencyQueue = LatencyQueue()

    def __deepcopy__(self, memo):
        return self
