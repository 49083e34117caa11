"""Scan-to-map registration: the lidar pose in the prior map.

Each new (deskewed) scan is moved to the body frame, voxel-filtered and registered against the
map cropped around the initial guess, with Open3D: NDT (``registration_ndt``), ICP point-to-point,
ICP point-to-plane or generalized ICP. Point-to-plane ICP is Open3D's algorithm run on a k-d tree
kept per map crop (``MapIndex.point_to_plane_icp``; Open3D rebuilds one on every call, which
cost more than the registration). The initial guess is the EKF prediction (seed 002). The
result comes with a covariance: the inverse of the point-to-plane information of the final
alignment scaled by the fit's squared RMS and ``covariance_scale``, a fitness score, a converged flag and the
compute time. A result that jumps further from the prediction than the gates, or fits too few
points, is rejected and counted, as Autoware's NDT matcher does; the filter then keeps going on
the IMU.
"""

import dataclasses as dc
import math
import re
import time

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.framework import LeafSystem
from scipy.spatial import cKDTree

from lbdrake.errors import ScenarioError
from lbdrake.geometry.open3d_threads import one_thread
from lbdrake.lazy_import import o3d  # Open3D, loaded on its first use
from lbdrake.mapping.prior_map import PriorMap
from lbdrake.messages import LidarScan

# ndt_icp: NDT from the guess, then point-to-plane ICP from NDT's result (coarse to fine).
MATCHERS = ("ndt", "icp", "icp_plane", "gicp", "ndt_icp")


@dc.dataclass
class ScanMatcherConfig:
    # ndt_icp (default): NDT, then point-to-plane ICP; plain "ndt" is Open3D's NDT alone, which
    # leaves several centimetres of error in the car park (README, localization).
    method: str = "ndt_icp"
    voxel_size_m: float = 0.4  # scan downsampling
    # NDT cell sizes, coarse to fine (multi-resolution NDT, Magnusson 2009).
    ndt_resolutions_m: list[float] = dc.field(default_factory=lambda: [1.0])
    max_correspondence_m: float = 1.0  # ICP family
    # The ICP family finishes with a pass at this tighter correspondence distance.
    refine_correspondence_m: float = 0.3
    max_iterations: int = 30
    # Tracking: ndt_icp skips its coarse NDT stage when the previous scan matched (was
    # accepted) at most this long before, as KISS-ICP and Autoware track from the last pose: the
    # EKF's guess is then within millimetres, well inside ICP's basin. After a rejection, a
    # dropout or at the start, NDT runs. 0: NDT on every scan.
    track_within_s: float = 0.25
    map_voxel_m: float = 0.4  # the map as registration target
    crop_radius_m: float = 30.0  # map cropped around the guess (re-cropped after
    # the guess moved a quarter of it)
    # Gates against the prediction for gross failures; finer consistency is the EKF's
    # Mahalanobis gate, which knows how uncertain the prediction is.
    max_translation_jump_m: float = 2.0
    max_rotation_jump_deg: float = 10.0
    min_fitness: float = 0.3
    # The information-matrix covariance assumes independent point errors; registration errors
    # are correlated (discretisation, local minima), so it is inflated (x25 = sigma x5) and floored.
    covariance_scale: float = 25.0
    min_sigma_m: float = 0.01
    min_sigma_rad: float = 0.001

    def validate(self, prefix: str) -> None:
        if self.method not in MATCHERS:
            raise ScenarioError(
                f"field '{prefix}.method': unknown matcher '{self.method}' (one of {', '.join(MATCHERS)})"
            )
        if not self.ndt_resolutions_m or any(not (math.isfinite(r) and r > 0) for r in self.ndt_resolutions_m):
            raise ScenarioError(f"field '{prefix}.ndt_resolutions_m': needs cell sizes > 0")
        for f in dc.fields(self):
            v = getattr(self, f.name)
            if f.name == "track_within_s":
                if not (math.isfinite(v) and v >= 0):
                    raise ScenarioError(f"field '{prefix}.{f.name}': must be >= 0, got {v}")
            elif f.name not in ("method", "ndt_resolutions_m") and not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"field '{prefix}.{f.name}': must be > 0, got {v}")
        if self.min_fitness > 1:
            raise ScenarioError(f"field '{prefix}.min_fitness': a fraction in (0, 1]")


@dc.dataclass(frozen=True)
class MatchResult:
    X_WB: RigidTransform
    covariance: np.ndarray  # 6 x 6, order [x, y, z, roll, pitch, yaw] (world translation,
    # body-frame rotation error)
    fitness: float
    rmse: float
    converged: bool
    rejected: bool
    reason: str
    compute_ms: float


class MapIndex:
    """The map as Open3D clouds, with normals, cropped around a point on demand."""

    def __init__(self, prior: PriorMap, voxel_m: float = 0.0):
        self.prior = prior
        pts, nrm = prior.points, prior.normals
        if voxel_m > 0:
            # One map point per voxel and facing direction, chosen, not averaged: averaging
            # would merge the two faces of a thin wall into a surface inside it.
            v = np.floor(pts / voxel_m).astype(np.int64) + (1 << 19)
            face = np.argmax(np.abs(nrm), axis=1) * 2 + (nrm[np.arange(len(nrm)), np.argmax(np.abs(nrm), axis=1)] > 0)
            key = (((v[:, 0] << 20) | v[:, 1]) << 20 | v[:, 2]) * 8 + face
            _, first = np.unique(key, return_index=True)
            first.sort()
            pts, nrm = pts[first], nrm[first]
        self.cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        self.cloud.normals = o3d.utility.Vector3dVector(nrm)
        self._xy = pts[:, :2]

        self._cached: tuple | None = None  # (centre, radius, cloud)
        self._search: tuple | None = None  # (cloud, its k-d tree)

    def crop(self, center_xy, radius: float) -> "o3d.geometry.PointCloud":
        c = np.asarray(center_xy, float)[:2]
        if self._cached is not None:
            c0, r0, cloud = self._cached
            if r0 == radius and np.hypot(*(c - c0)) <= radius / 4:
                return cloud
        d2 = np.sum((self._xy - c) ** 2, axis=1)
        cloud = self.cloud.select_by_index(np.flatnonzero(d2 <= (1.25 * radius) ** 2))
        self._cached = (c, radius, cloud)
        return cloud

    def _tree(self, cloud: "o3d.geometry.PointCloud") -> cKDTree:
        if self._search is None or self._search[0] is not cloud:
            # Sliding-midpoint splits: built in 2/3 of the time of a balanced tree, and
            # answer these queries faster.
            self._search = (cloud, cKDTree(np.asarray(cloud.points), balanced_tree=False))
        return self._search[1]

    def correspondences(
        self, cloud: "o3d.geometry.PointCloud", points_W: np.ndarray, max_distance: float
    ) -> np.ndarray:
        """(K, 2) [point index, nearest point of ``cloud``] for the points within
        ``max_distance`` of it: Open3D's evaluate_registration correspondences, on a k-d tree
        built once per crop (Open3D builds one on every registration call: 10 ms for a car
        park crop, longer than the tracked registration itself)."""
        d, j = self._tree(cloud).query(points_W, distance_upper_bound=max_distance)
        ok = np.flatnonzero(np.isfinite(d))
        return np.column_stack([ok, j[ok]]).astype(np.int64)

    def point_to_plane_icp(
        self,
        cloud: "o3d.geometry.PointCloud",
        points: np.ndarray,
        T0: np.ndarray,
        max_distance: float,
        max_iterations: int,
    ):
        """Open3D's point-to-plane ``registration_icp`` on this crop's k-d tree: the same
        Gauss-Newton step per iteration (correspondences within ``max_distance``, the linearised
        point-to-plane least squares, the update applied on the left) and the same stop (relative
        change of fitness and inlier RMSE below 1e-6). Returns (T, fitness, inlier RMSE,
        correspondences at T)."""
        q_all, n_all = np.asarray(cloud.points), np.asarray(cloud.normals)
        T, prev = np.asarray(T0, float).copy(), None
        for i in range(max_iterations + 1):
            p = points @ T[:3, :3].T + T[:3, 3]
            corr = self.correspondences(cloud, p, max_distance)
            if len(corr) < 6:
                return T, 0.0, 0.0, corr
            p, q, n = p[corr[:, 0]], q_all[corr[:, 1]], n_all[corr[:, 1]]
            fitness, rmse = len(corr) / len(points), float(np.sqrt(np.mean(np.sum((p - q) ** 2, axis=1))))
            if i == max_iterations or (
                prev is not None and abs(prev[0] - fitness) < 1e-6 and abs(prev[1] - rmse) < 1e-6
            ):
                return T, fitness, rmse, corr
            prev = (fitness, rmse)
            J = np.concatenate([np.cross(p, n), n], axis=1)  # [rotation, translation]
            x = np.linalg.lstsq(J.T @ J, -J.T @ np.einsum("ij,ij->i", p - q, n), rcond=None)[0]
            step = np.eye(4)
            step[:3, :3] = RollPitchYaw(x[:3]).ToRotationMatrix().matrix()
            step[:3, 3] = x[3:]
            T = step @ T
        return T, fitness, rmse, corr


def register(
    points_B: np.ndarray,
    map_index: MapIndex,
    X_WB_guess: RigidTransform,
    config: ScanMatcherConfig,
    method: str | None = None,
    tracking: bool = False,
) -> MatchResult:
    """Registers body-frame scan points against the map from a guess; gates the result.
    ``tracking``: the guess comes from a recent match, so ndt_icp starts at its ICP stage."""
    with one_thread():
        return _register(points_B, map_index, X_WB_guess, config, method, tracking)


def _register(points_B, map_index, X_WB_guess, config, method, tracking=False) -> MatchResult:
    method = method or config.method
    t0 = time.perf_counter()
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_B, float)))
    src = src.voxel_down_sample(config.voxel_size_m)
    tgt = map_index.crop(X_WB_guess.translation(), config.crop_radius_m)
    init = X_WB_guess.GetAsMatrix4()
    if len(src.points) < 20 or len(tgt.points) < 20:
        return MatchResult(
            X_WB_guess, np.eye(6) * 1e6, 0.0, math.inf, False, True, "too few points", 1e3 * (time.perf_counter() - t0)
        )
    crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.max_iterations)
    try:
        tracked = _track(src, tgt, map_index, init, config) if tracking and method == "ndt_icp" else None
        result, fitness, main_corr = tracked or _coarse_to_fine(src, tgt, map_index, init, config, crit, method)
    except RuntimeError as e:
        # Open3D raises for a map crop it cannot register against (NDT: "No target NDT voxels"
        # when the map near the guess is too sparse for a cell): a rejected scan, counted, not a crash.
        return MatchResult(
            X_WB_guess,
            np.eye(6) * 1e6,
            0.0,
            math.inf,
            False,
            True,
            f"registration failed: {_open3d_message(e)}",
            1e3 * (time.perf_counter() - t0),
        )
    T = np.asarray(result.transformation)
    compute_ms = 1e3 * (time.perf_counter() - t0)
    X = RigidTransform(T)
    rmse = float(result.inlier_rmse)
    # The covariance is judged at the main correspondence distance for every method (the main
    # ICP stage's correspondences; NDT has none, they are searched), so that the tight final
    # pass does not discard the far surfaces that constrain a corridor's length.
    cov = _covariance(src, tgt, T, rmse, config, main_corr if len(main_corr) else None)
    jump = X_WB_guess.inverse() @ X
    d_trans = float(np.linalg.norm(jump.translation()))
    d_rot = math.degrees(jump.rotation().ToAngleAxis().angle())
    rejected, reason = False, ""
    if fitness < config.min_fitness:
        rejected, reason = True, f"fitness {fitness:.2f} < {config.min_fitness}"
    elif d_trans > config.max_translation_jump_m:
        rejected, reason = True, f"jump {d_trans:.2f} m from the prediction"
    elif d_rot > config.max_rotation_jump_deg:
        rejected, reason = True, f"jump {d_rot:.1f} deg from the prediction"
    return MatchResult(X, cov, fitness, rmse, fitness > 0, rejected, reason, compute_ms)


def _plane_icp(map_index, src, tgt, init, max_distance, config):
    """Point-to-plane ICP on the crop's kept k-d tree, as an Open3D RegistrationResult."""
    T, fitness, rmse, corr = map_index.point_to_plane_icp(
        tgt, np.asarray(src.points), init, max_distance, config.max_iterations
    )
    result = o3d.pipelines.registration.RegistrationResult()
    result.transformation, result.fitness, result.inlier_rmse = T, fitness, rmse
    result.correspondence_set = o3d.utility.Vector2iVector(corr.astype(np.int32))
    return result


def _open3d_message(e: Exception) -> str:
    """Open3D's error text without its colour codes and source location."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(e)).strip()
    return text.rsplit(": ", 1)[-1][:120]


def _coarse_to_fine(src, tgt, map_index, init, config, crit, method):
    """(final result, fitness, main-stage correspondences) of ``method`` from ``init``."""
    reg = o3d.pipelines.registration
    if method in ("ndt", "ndt_icp"):
        for res in config.ndt_resolutions_m:
            opt = reg.NormalDistributionsTransformOption()
            opt.voxel_size = res
            opt.max_iteration = config.max_iterations
            result = reg.registration_ndt(src, tgt, opt, init)
            init = np.asarray(result.transformation)
    if method in ("ndt_icp", "icp_plane"):
        result = _plane_icp(map_index, src, tgt, init, config.max_correspondence_m, config)
    elif method == "icp":
        result = reg.registration_icp(
            src,
            tgt,
            config.max_correspondence_m,
            init,
            reg.TransformationEstimationPointToPoint(),
            crit,
        )
    elif method == "gicp":
        result = reg.registration_generalized_icp(
            src,
            tgt,
            config.max_correspondence_m,
            init,
            reg.TransformationEstimationForGeneralizedICP(),
            crit,
        )
    elif method != "ndt":
        raise ValueError(f"unknown matcher '{method}'")
    # Fitness (fraction of scan points with a map point within max_correspondence_m) is judged
    # on the main stage: the tight final pass counts fewer by design.
    fitness = float(result.fitness)
    main_corr = np.asarray(result.correspondence_set)
    if method in ("ndt_icp", "icp_plane"):
        fine = _plane_icp(
            map_index, src, tgt, np.asarray(result.transformation), config.refine_correspondence_m, config
        )
    elif method != "ndt":
        est = {
            "icp": reg.TransformationEstimationPointToPoint(),
            "gicp": reg.TransformationEstimationForGeneralizedICP(),
        }[method]
        fine = (reg.registration_generalized_icp if method == "gicp" else reg.registration_icp)(
            src, tgt, config.refine_correspondence_m, np.asarray(result.transformation), est, crit
        )
    if method != "ndt" and fine.fitness > 0:
        result = fine
    return result, fitness, main_corr


def _track(src, tgt, map_index, init, config):
    """ndt_icp from a guess within millimetres: only the tight point-to-plane pass, then the
    main stage's fitness and correspondences at max_correspondence_m, searched once at the
    result. None when the tight pass finds nothing (the guess was not that good after all)."""
    fine = _plane_icp(map_index, src, tgt, init, config.refine_correspondence_m, config)
    if fine.fitness <= 0:
        return None
    T, P = np.asarray(fine.transformation), np.asarray(src.points)
    # A point's nearest map point is the same at any search distance: only the points the
    # tight pass left unmatched are searched again, out to max_correspondence_m.
    tight = np.asarray(fine.correspondence_set).astype(np.int64)
    unmatched = np.ones(len(P), bool)
    unmatched[tight[:, 0]] = False
    rest = np.flatnonzero(unmatched)
    far = map_index.correspondences(tgt, P[rest] @ T[:3, :3].T + T[:3, 3], config.max_correspondence_m)
    corr = np.concatenate([tight, np.column_stack([rest[far[:, 0]], far[:, 1]])])
    corr = corr[np.argsort(corr[:, 0], kind="stable")]
    return fine, len(corr) / max(len(P), 1), corr


def _covariance(src, tgt, T, rmse, config, corr=None) -> np.ndarray:
    """Pose covariance from the point-to-plane information of the final alignment: for each
    correspondence (source point p moved by T, target normal n) J = [p x n; n] on a left
    perturbation [dtheta_W; dt] of T, info = sum J J^T, cov = sigma^2 info^-1 with sigma the
    point-to-plane RMS. Unlike a point-to-point information matrix this sees degenerate
    directions (a corridor's length) and leaves them uncertain. Returned in the EKF's order:
    body position, then body-frame rotation."""
    if corr is None:
        corr = np.asarray(
            o3d.pipelines.registration.evaluate_registration(
                src, tgt, config.max_correspondence_m, T
            ).correspondence_set
        )
    if len(corr) < 10 or not tgt.has_normals():
        return np.eye(6) * 1e6
    p = np.asarray(src.points)[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
    q = np.asarray(tgt.points)[corr[:, 1]]
    n = np.asarray(tgt.normals)[corr[:, 1]]
    J = np.concatenate([np.cross(p, n), n], axis=1)  # (N, 6): [rotation, translation]
    info = J.T @ J
    resid = np.einsum("ij,ij->i", p - q, n)
    sigma2 = max(float(np.sqrt(np.mean(resid**2))), config.min_sigma_m) ** 2 * config.covariance_scale
    cov_rt = sigma2 * np.linalg.pinv(info + 1e-9 * np.eye(6), rcond=1e-12)
    P = np.zeros((6, 6))
    P[:3, :3], P[3:, 3:] = cov_rt[3:, 3:], cov_rt[:3, :3]
    P[:3, 3:], P[3:, :3] = cov_rt[3:, :3], cov_rt[:3, 3:]
    # [dt; dth_W] about the world origin -> body position dp = dt + dth_W x p_WB, body-frame
    # rotation R^T dth_W.
    R, t = T[:3, :3], T[:3, 3]
    G = np.eye(6)
    G[:3, 3:] = -np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    G[3:, 3:] = R.T
    P = G @ P @ G.T
    floor = np.array([config.min_sigma_m] * 3 + [config.min_sigma_rad] * 3) ** 2
    P[np.diag_indices(6)] = np.maximum(np.diag(P), floor)
    return 0.5 * (P + P.T)


# The ``diagnostics`` output: the last registration's fitness, inlier RMSE (m, -1 when none),
# compute time (ms), whether it converged (0/1), and the running counts of accepted and rejected scans.
MatcherDiagnostics = namedview(
    "MatcherDiagnostics", ["fitness", "rmse_m", "compute_ms", "converged", "accepted_count", "rejected_count"]
)


class ScanMatcher(LeafSystem):
    """Inputs ``scan`` (deskewed LidarScan), ``guess`` [x, y, z, roll, pitch, yaw] (the EKF's
    predicted body pose). Outputs ``measurement`` [stamp, accepted, x, y, z, roll, pitch, yaw]
    (body pose at the scan end; stamp -1 before the first), ``covariance`` (36, row major) and
    ``diagnostics`` (``MatcherDiagnostics``)."""

    def __init__(
        self,
        config: ScanMatcherConfig,
        prior: PriorMap,
        X_BS: RigidTransform,
        period_s: float,
        offset_s: float,
        name: str = "scan_matcher",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._map = MapIndex(prior, config.map_voxel_m)
        self._X_BS = X_BS
        self._scan = self.DeclareAbstractInputPort("scan", AbstractValue.Make(LidarScan.empty()))
        self._guess = self.DeclareVectorInputPort("guess", 6)
        # Discrete state: measurement (8), covariance (36), diagnostics (6), last scan stamp.
        x0 = np.concatenate([[-1.0, 0, 0, 0, 0, 0, 0, 0], np.eye(6).ravel() * 1e6, np.zeros(6), [-1.0]])
        self._xd = self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, offset_s, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        get = lambda lo, hi: lambda c, o: o.SetFromVector(c.get_discrete_state(self._xd).value()[lo:hi])
        self.DeclareVectorOutputPort("measurement", 8, get(0, 8), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("covariance", 36, get(8, 44), prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "diagnostics", len(MatcherDiagnostics.get_fields()), get(44, 50), prerequisites_of_calc={self.xd_ticket()}
        )

    @property
    def map_index(self) -> MapIndex:
        return self._map

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._xd).get_value().copy()
        scan = self._scan.Eval(context)
        if len(scan) == 0 or scan.stamp == x[50]:
            return
        g = self._guess.Eval(context)
        X_guess = RigidTransform(RollPitchYaw(g[3:6]), g[:3])
        points_B = scan.xyz.astype(float) @ self._X_BS.rotation().matrix().T + self._X_BS.translation()
        # x[0:2]: the previous result's stamp (scan end) and whether it was accepted.
        tracking = bool(x[1]) and x[0] >= 0 and scan.stamp + scan.period_s - x[0] <= self._config.track_within_s + 1e-9
        r = register(points_B, self._map, X_guess, self._config, tracking=tracking)
        rpy = RollPitchYaw(r.X_WB.rotation()).vector()
        diag = MatcherDiagnostics(x[44:50])
        accepted_count, rejected_count = diag.accepted_count + (not r.rejected), diag.rejected_count + r.rejected
        x[:8] = [scan.stamp + scan.period_s, 0.0 if r.rejected else 1.0, *r.X_WB.translation(), *rpy]
        x[8:44] = r.covariance.ravel()
        x[44:50] = [
            r.fitness,
            r.rmse if math.isfinite(r.rmse) else -1,
            r.compute_ms,
            float(r.converged),
            accepted_count,
            rejected_count,
        ]
        x[50] = scan.stamp
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x)
