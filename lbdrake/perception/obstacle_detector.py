"""Lidar obstacle detection: ground removal, Euclidean clustering, one obstacle per cluster.

Pipeline per scan: points to the vehicle body frame (mount X_BS) -> drop the rover's own
footprint, points beyond ``max_range_m`` and the ground (a height cut, or a RANSAC plane with
Open3D ``segment_plane``) -> voxel downsampling -> Euclidean clustering with Open3D DBSCAN ->
per cluster: point count, rings, centroid and oriented footprint (L-shape fit; OpenCV
``minAreaRect`` for the extent) in the world frame from the vehicle pose input. Clusters with fewer than ``min_points`` points or
``min_rings`` rings are dropped (a few points on one ring look like curbs and clutter; seed 003
§2.1.2). Clusters larger than ``max_cluster_extent_m`` are structure (walls): they are split
into grid cells and reported as static obstacles with ids fixed to their cell. The rest are
tracked (constant-velocity Kalman filters) so that obstacles keep ids and get velocities.
"""

import dataclasses as dc
import math

import cv2
import numpy as np
import open3d as o3d
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from lbdrake.geometry.open3d_threads import one_thread
from lbdrake.perception import tracking
from lbdrake.messages import STEREO_RING_OFFSET, LidarScan, Obstacle, ObstacleList
from lbdrake.errors import ScenarioError

_STRUCTURE_ID_BASE = 1_000_000
_TRACK_ID_BASE = 100_000


@dc.dataclass
class ObstacleDetectorConfig:
    ground_removal: str = "height"          # "height" or "ransac"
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
    max_cluster_extent_m: float = 2.0
    structure_cell_m: float = 1.0
    # Half extents of the box around the body origin whose points are the rover itself.
    self_box_half_m: list[float] = dc.field(default_factory=lambda: [0.35, 0.28])
    # Detection + tracking time after the scan ends.
    processing_latency_s: float = 0.1
    # Cluster centroids of partly seen objects wander by ~0.1-0.3 m from scan to scan (the lidar
    # and stereo see different faces): a looser measurement model keeps their velocities calm.
    tracker: tracking.TrackerConfig = dc.field(
        default_factory=lambda: tracking.TrackerConfig(measurement_sigma_m=0.15))

    def validate(self, prefix: str) -> None:
        if self.ground_removal not in ("height", "ransac"):
            raise ScenarioError(f"field '{prefix}.ground_removal': 'height' or 'ransac', "
                                f"got '{self.ground_removal}'")
        for name in ("max_range_m", "voxel_size_m", "cluster_eps_m", "max_cluster_extent_m",
                     "structure_cell_m", "ransac_distance_m"):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0")
        for name in ("min_points", "min_rings"):
            if getattr(self, name) < 1:
                raise ScenarioError(f"field '{prefix}.{name}': must be >= 1")
        if self.processing_latency_s < 0 or self.ground_clearance_m < 0:
            raise ScenarioError(f"field '{prefix}': latencies and clearances must be >= 0")


@dc.dataclass(frozen=True)
class Cluster:
    p_W: tuple                   # footprint centre
    yaw: float
    half_extents: tuple
    centroid_W: tuple            # 3-D centroid
    points: int
    rings: int
    height_m: float
    structure: bool = False      # a cell of a cluster too large to be an object (a wall)
    z_min: float = 0.0


def segment(points_B: np.ndarray, rings: np.ndarray, X_WB: RigidTransform,
            config: ObstacleDetectorConfig) -> list[Cluster]:
    """Clusters of one scan's points (body frame) in the world frame."""
    if len(points_B) == 0:
        return []
    p = points_B
    r_xy = np.hypot(p[:, 0], p[:, 1])
    sx, sy = config.self_box_half_m
    keep = (r_xy <= config.max_range_m) & ~((np.abs(p[:, 0]) <= sx) & (np.abs(p[:, 1]) <= sy))
    if config.ground_removal == "height":
        keep &= p[:, 2] >= config.ground_clearance_m
        p, rings = p[keep], rings[keep]
    else:
        p, rings = p[keep], rings[keep]
        if len(p) > 3:
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
            plane, inliers = cloud.segment_plane(config.ransac_distance_m, 3, 100,
                                                 probability=0.99999999)
            if abs(plane[2]) > 0.9:   # a horizontal plane: the ground
                mask = np.ones(len(p), bool)
                mask[inliers] = False
                n = np.asarray(plane[:3]) / np.linalg.norm(plane[:3]) * np.sign(plane[2])
                height = (p @ n + plane[3] * np.sign(plane[2]) / np.linalg.norm(plane[:3]))
                mask &= height >= config.ground_clearance_m
                p, rings = p[mask], rings[mask]
    if len(p) < config.min_points:
        return []
    # DBSCAN on one point per voxel; every point then takes its voxel's label.
    _, first, inv = np.unique(_cell_keys(p, config.voxel_size_m), return_index=True, return_inverse=True)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p[first]))
    labels = np.asarray(cloud.cluster_dbscan(config.cluster_eps_m, 2, print_progress=False))
    full_label = labels[inv.ravel()]
    R = X_WB.rotation().matrix()
    out = []
    for lab in range(labels.max() + 1 if len(labels) else 0):
        m = full_label == lab
        n = int(m.sum())
        r = rings[m]
        lidar_rings = len(np.unique(r[r < STEREO_RING_OFFSET]))
        stereo_points = int(np.count_nonzero(r >= STEREO_RING_OFFSET))
        if n < config.min_points or (lidar_rings < config.min_rings and stereo_points < config.min_stereo_points):
            continue
        rings_seen = lidar_rings
        pw = p[m] @ R.T + X_WB.translation()
        out.extend(_footprints(pw, n, rings_seen, config))
    return out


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
    c1, c2 = xy @ e1.T, xy @ e2.T                                  # (N, A)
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
    # A seen face is a noisy line: put its edge at the median of the points on it.
    for axis, (c, on) in enumerate(((c1[:, k], on1[:, k]), (c2[:, k], ~on1[:, k]))):
        if on.sum() >= 3:
            face = c[on]
            lo, hi = edges[axis]
            side = 0 if abs(np.median(face) - lo) < abs(np.median(face) - hi) else 1
            edges[axis][side] = float(np.median(face))
    (lo_1, hi_1), (lo_2, hi_2) = edges
    centre = u * (lo_1 + hi_1) / 2 + v * (lo_2 + hi_2) / 2
    half = (max(hi_1 - lo_1, 0.05) / 2, max(hi_2 - lo_2, 0.05) / 2)
    yaw = float(theta[k])
    if half[1] > half[0]:
        half, yaw = (half[1], half[0]), yaw + math.pi / 2
    return (float(centre[0]), float(centre[1])), yaw, half


def _footprints(pw: np.ndarray, n: int, rings: int, config) -> list[Cluster]:
    (_, _), (w, h), _ = cv2.minAreaRect(pw[:, :2].astype(np.float32))
    if max(w, h) <= config.max_cluster_extent_m:
        xy = pw[:, :2]
        if len(xy) > 400:     # the fit needs the shape, not every point
            xy = xy[np.linspace(0, len(xy) - 1, 400).astype(int)]
        centre, yaw, half = l_shape_footprint(xy)
        return [Cluster(centre, yaw, half, tuple(pw.mean(axis=0)), n, rings, float(pw[:, 2].max()),
                        z_min=float(pw[:, 2].min()))]
    # Structure: one static footprint per occupied grid cell.
    keys = _cell_keys(pw[:, :2], config.structure_cell_m)
    order = np.argsort(keys, kind="stable")
    bounds = np.flatnonzero(np.diff(keys[order])) + 1
    out = []
    for group in np.split(order, bounds):
        q = pw[group]
        lo, hi = q[:, :2].min(axis=0), q[:, :2].max(axis=0)
        c = 0.5 * (lo + hi)
        half = np.maximum(0.5 * (hi - lo), 0.05)
        out.append(Cluster((float(c[0]), float(c[1])), 0.0, (float(half[0]), float(half[1])),
                           tuple(q.mean(axis=0)), len(group), rings, float(q[:, 2].max()),
                           structure=True, z_min=float(q[:, 2].min())))
    return out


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


class ObstacleDetector(LeafSystem):
    """Inputs: ``scan`` (LidarScan; raw or deskewed), ``ego_state`` [x, y, yaw, vx, vy,
    yaw_rate] (estimate). Output: ``obstacles`` (ObstacleList, world frame, source "lidar")."""

    def __init__(self, config: ObstacleDetectorConfig, X_BS: RigidTransform, rate_hz: float,
                 name: str = "obstacle_detector"):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._X_BS = X_BS
        self._scan = self.DeclareAbstractInputPort("scan", AbstractValue.Make(LidarScan.empty()))
        self._ego = self.DeclareVectorInputPort("ego_state", 6)
        # State: (last processed scan stamp, tracker, pending result, its delivery time, delivered).
        self._state = self.DeclareAbstractState(AbstractValue.Make(_DetectorState()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        self.DeclareAbstractOutputPort("obstacles", lambda: AbstractValue.Make(ObstacleList()),
                                       self._calc, prerequisites_of_calc={self.xa_ticket(), self.time_ticket()})

    def detect(self, scan: LidarScan, X_WB: RigidTransform) -> list[Cluster]:
        points_B = scan.xyz.astype(float) @ self._X_BS.rotation().matrix().T + self._X_BS.translation()
        with one_thread():
            return segment(points_B, scan.ring, X_WB, self._config)

    def _update(self, context, state):
        slot = state.get_mutable_abstract_state(self._state)
        old: _DetectorState = slot.get_value()
        t = context.get_time()
        delivered = old.delivered
        if old.pending is not None and t + 1e-9 >= old.pending_time:
            delivered = old.pending
        scan = self._scan.Eval(context)
        if len(scan) == 0 or scan.stamp == old.last_stamp:
            slot.set_value(dc.replace(old, delivered=delivered,
                                      pending=None if delivered is old.pending else old.pending))
            return
        x, y, yaw = self._ego.Eval(context)[:3]
        X_WB = RigidTransform(RotationMatrix.MakeZRotation(yaw), [x, y, 0.0])
        clusters = self.detect(scan, X_WB)
        t_scan = scan.stamp + scan.period_s
        cfg = self._config
        small = [c for c in clusters if not c.structure]
        big = [c for c in clusters if c.structure]
        tracker = tracking.step(old.tracker, small, t_scan, cfg.tracker)
        obstacles = []
        for c in big:
            obstacles.append(Obstacle(id=structure_id(c.p_W, cfg.structure_cell_m), name="", source="lidar",
                                      stamp=t_scan, p_W=c.p_W, yaw=c.yaw, half_extents=c.half_extents,
                                      static=True, z_range=(c.z_min, c.height_m)))
        for tr in tracker.tracks:
            if tr.last_update != t_scan:
                continue      # coasting tracks are the controller's memory to keep
            known = tr.hits >= cfg.tracker.confirm_hits
            obstacles.append(Obstacle(id=_TRACK_ID_BASE + tr.id, name="", source="lidar", stamp=t_scan,
                                      p_W=(float(tr.x[0]), float(tr.x[1])), yaw=tr.yaw,
                                      half_extents=tr.half_extents,
                                      v_W=(float(tr.x[2]), float(tr.x[3])) if known else (0.0, 0.0),
                                      velocity_known=known,
                                      position_sigma=tr.position_sigma, velocity_sigma=tr.velocity_sigma))
        result = ObstacleList(tuple(obstacles))
        slot.set_value(_DetectorState(last_stamp=scan.stamp, tracker=tracker, pending=result,
                                      pending_time=t + cfg.processing_latency_s, delivered=delivered))

    def _calc(self, context, output):
        s: _DetectorState = context.get_abstract_state(self._state).get_value()
        if s.pending is not None and context.get_time() + 1e-9 >= s.pending_time:
            output.set_value(s.pending)
        else:
            output.set_value(s.delivered)


@dc.dataclass(frozen=True)
class _DetectorState:
    last_stamp: float = -1.0
    tracker: tracking.TrackerState = tracking.TrackerState()
    pending: ObstacleList | None = None
    pending_time: float = 0.0
    delivered: ObstacleList = ObstacleList()

    def __deepcopy__(self, memo):
        return self
