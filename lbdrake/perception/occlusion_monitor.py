"""How much of each hidden approach the rover can vouch for (for occlusion-aware caution).

An approach is a lane that crosses the rover's path at a conflict point (from the map: the
cross road's near lane at the blind corner). Every update, sample points along it from the
conflict point outwards are tested: a point counts as observed when it is in line of sight of a
rover sensor through the static scene (Autoware's occlusion_spot idea) *and* that sensor could
detect a phantom agent of the approach's height there: for a lidar, at least ``min_rings`` of
its beams cross the phantom above the ground cut; for a camera, the point is inside its frustum
and depth range. The visible length is the distance along the lane to the first point not
observed; a phantom agent is assumed just beyond it.

That second test matters at the blind corner: on the 0.15 m RC car at most two VLP-16 rings
land above the 0.1 m ground cut, so the lidar can never vouch for a lane free of RC cars, only
the forward stereo camera can, and only inside its 87 degree field of view."""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem


@dc.dataclass
class ApproachConfig:
    name: str = "cross_road"
    # Where the approach meets the rover's path, then outwards along the hidden lane.
    lane: list[list[float]] = dc.field(default_factory=lambda: [[1.75, 0.0], [1.75, 12.0]])
    # Height of the phantom agent on this approach (the RC car of seed 003: 0.15 m).
    height_m: float = 0.15


@dc.dataclass(frozen=True)
class LidarCoverage:
    X_BS: RigidTransform
    elevations_rad: np.ndarray
    ground_cut_m: float
    min_rings: int
    max_range_m: float

    def detects(self, foot_S: np.ndarray, centre_S: np.ndarray, height_m: float, sensor_height_m: float) -> np.ndarray:
        """Per phantom (its foot and centre in the sensor frame; a level lidar): enough beams
        cross it between the ground cut and its top."""
        d = np.hypot(foot_S[:, 0], foot_S[:, 1])
        z = sensor_height_m + d[:, None] * np.tan(self.elevations_rad)[None, :]   # beam heights above ground
        rings = np.sum((z >= self.ground_cut_m) & (z <= height_m), axis=1)
        return (rings >= self.min_rings) & (d <= self.max_range_m)


@dc.dataclass(frozen=True)
class CameraCoverage:
    X_BS: RigidTransform          # camera frame C: x right, y down, z forward
    tan_half_h: float
    tan_half_v: float
    max_range_m: float

    def detects(self, foot_S: np.ndarray, centre_S: np.ndarray, height_m: float, sensor_height_m: float) -> np.ndarray:
        """Per phantom: its centre inside the frustum and the depth range."""
        z = centre_S[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return ((z > 0.1) & (np.abs(centre_S[:, 0] / z) <= self.tan_half_h)
                    & (np.abs(centre_S[:, 1] / z) <= self.tan_half_v) & (z <= self.max_range_m))


def _lane_samples(approach: ApproachConfig, spacing_m: float):
    """(arc lengths from the conflict point, (N, 2) ground points, phantom height) of a lane."""
    pts = np.asarray(approach.lane, float)
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    s = np.arange(0.0, seg_len.sum() + 1e-9, spacing_m)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    xy = pts[i] + seg[i] / seg_len[i, None] * (s - cum[i])[:, None]
    return s, xy, float(approach.height_m)


def _static_geometry(raycaster) -> np.ndarray:
    """Per raycaster geometry index, and for a miss (-1, the last entry): part of the static scene?"""
    moving = set(raycaster.dynamic_frames)
    return np.array([g.frame_id not in moving for g in raycaster.geometries] + [False])


def observed_points(raycaster, is_static: np.ndarray, X_WB: RigidTransform, coverages, poses: dict,
                    xy: np.ndarray, height_m: float) -> np.ndarray:
    """Which ground points (N, 2) some sensor (coverages, mounted at X_BS on a body at X_WB) sees
    and could detect a phantom at. Only the static scene hides a lane: a moving body would be
    seen itself. ``poses``: every moving frame's pose, for the ray cast."""
    target = np.column_stack([xy, np.full(len(xy), 0.5 * height_m)])
    foot = np.column_stack([xy, np.zeros(len(xy))])
    out = np.zeros(len(xy), bool)
    for cov in coverages:
        X_WS = X_WB @ cov.X_BS
        o = X_WS.translation()
        R = X_WS.rotation().matrix()
        ok = cov.detects((foot - o) @ R, (target - o) @ R, height_m, float(o[2]))
        idx = np.flatnonzero(ok & ~out)
        if len(idx) == 0:
            continue
        d = target[idx] - o
        dist = np.linalg.norm(d, axis=1)
        hits = raycaster.cast(o[None, :], d / dist[:, None], poses)
        blocked = is_static[hits.geometry] & (hits.t_hit < dist - 0.05)
        out[idx[~blocked]] = True
    return out


def _visible_length(s: np.ndarray, seen: np.ndarray) -> float:
    """Arc length of the first sample not observed (the whole lane when all are)."""
    hidden = np.flatnonzero(~seen)
    return float(s[hidden[0]]) if len(hidden) else float(s[-1])


def fixed_sensor_visible_lengths(approaches, raycaster, coverages, spacing_m: float = 0.25) -> np.ndarray:
    """Visible length of each approach from world-fixed sensors (the pole camera; each coverage's
    X_BS is its pose in the world): along the lane from the conflict point to the first point
    outside their frustum or depth range, or hidden from them by the static scene."""
    far = RigidTransform([0.0, 0.0, -1e4])          # moving bodies out of the way: walls only
    poses = {f: far for f in raycaster.dynamic_frames}
    is_static = _static_geometry(raycaster)
    out = []
    for a in approaches:
        s, xy, h = _lane_samples(a, spacing_m)
        out.append(_visible_length(s, observed_points(raycaster, is_static, RigidTransform(), coverages,
                                                      poses, xy, h)))
    return np.asarray(out)


class OcclusionMonitor(LeafSystem):
    """Input ``query``. Output ``visible_length`` (m, one per approach)."""

    def __init__(self, approaches, raycaster, ego_frame_id, coverages, rate_hz: float = 10.0,
                 spacing_m: float = 0.25, name: str = "occlusion_monitor"):
        super().__init__()
        self.set_name(name)
        self._rc = raycaster
        self._ego = ego_frame_id
        self._coverages = list(coverages)
        self._samples = [_lane_samples(a, spacing_m) for a in approaches]
        self._is_static = _static_geometry(raycaster)
        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        n = max(1, len(approaches))
        self._xd = self.DeclareDiscreteState(np.zeros(n))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("visible_length", self._xd)

    def observed(self, query, xy: np.ndarray, height_m: float) -> np.ndarray:
        """Which ground points (N, 2) some rover sensor sees and could detect a phantom at."""
        poses = {f: query.GetPoseInWorld(f) for f in self._rc.dynamic_frames}
        return observed_points(self._rc, self._is_static, query.GetPoseInWorld(self._ego), self._coverages,
                               poses, xy, height_m)

    def visible_lengths(self, query) -> np.ndarray:
        out = [_visible_length(s, self.observed(query, xy, h)) for s, xy, h in self._samples]
        return np.asarray(out if out else [0.0])

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._xd).SetFromVector(self.visible_lengths(self._query.Eval(context)))


def pole_camera_lane_coverage(camera, approaches, raycaster) -> list[float]:
    """How far along each hidden approach the pole camera sees (its frustum, depth range and the
    walls): what its V2I data vouches for. ``camera`` is the InfrastructureCameraConfig;
    ``raycaster`` mirrors the static scene."""
    from lbdrake.sensors.infrastructure_camera import camera_pose

    tan_h = math.tan(math.radians(camera.hfov_deg) / 2)
    coverage = CameraCoverage(camera_pose(camera), tan_h, tan_h * camera.height / camera.width, camera.max_range_m)
    return list(fixed_sensor_visible_lengths(approaches, raycaster, [coverage]))
