"""How much of each hidden approach the rover can vouch for (for occlusion-aware caution).

An approach is a lane that crosses the rover's path at a conflict point (from the map: the
cross road's near lane at the blind corner). Every update, sample points along it from the
conflict point outwards are tested: a point counts as observed when it is in line of sight of a
rover sensor through the static scene (Autoware's occlusion_spot idea) *and* that sensor could
detect a phantom agent of the approach's height there: for a lidar, the phantom lies inside its
horizontal field of view and at least ``min_rings`` of its beams cross it above the ground cut
within the lidar's range; for a camera, the point is inside its frustum and depth range. The
visible length is the distance along the lane to the first point not observed; a phantom agent
is assumed just beyond it.

That second test matters at the blind corner: on the 0.15 m RC car at most two VLP-16 rings
land above the 0.1 m ground cut, so the lidar can never vouch for a lane free of RC cars, only
the forward stereo camera can, and only inside its 87 degree field of view. A forward-looking
solid-state lidar (the Livox HAP's 120 degrees) vouches for nothing beside or behind it."""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lbdrake.messages import LidarScan

# Where moving bodies are put for a cast against the static scene alone.
_OUT_OF_THE_WAY = RigidTransform([0.0, 0.0, -1e4])


@dc.dataclass
class ApproachConfig:
    name: str = "cross_road"
    # Where the approach meets the rover's path, then outwards along the hidden lane.
    lane: list[list[float]] = dc.field(default_factory=lambda: [[1.75, 0.0], [1.75, 12.0]])
    # Height of the phantom agent on this approach (the RC car of seed 003: 0.15 m).
    height_m: float = 0.15


def in_horizontal_sector(d_S: np.ndarray, fov_center_rad: float, horizontal_fov_rad: float) -> np.ndarray:
    """Per direction (N, 3) in a lidar's sensor frame S: is its azimuth inside the horizontal
    field of view, the sector of ``horizontal_fov_rad`` centred on ``fov_center_rad`` from S's x
    axis, counter-clockwise (edges included)? A 360 degree lidar sees every azimuth."""
    if horizontal_fov_rad >= 2 * math.pi - 1e-9:
        return np.ones(len(d_S), bool)
    azimuth = np.arctan2(d_S[:, 1], d_S[:, 0])
    off_centre = (azimuth - fov_center_rad + math.pi) % (2 * math.pi) - math.pi
    return np.abs(off_centre) <= horizontal_fov_rad / 2 + 1e-9


def _in_sensor_frame(X_WS: RigidTransform, xy: np.ndarray, z: float) -> np.ndarray:
    """Ground points (N, 2) lifted to height z, in the sensor frame."""
    p_W = np.column_stack([xy, np.full(len(xy), z)])
    return (p_W - X_WS.translation()) @ X_WS.rotation().matrix()


def _elevation(p_S: np.ndarray) -> np.ndarray:
    return np.arctan2(p_S[:, 2], np.hypot(p_S[:, 0], p_S[:, 1]))


@dc.dataclass(frozen=True)
class LidarCoverage:
    X_BS: RigidTransform
    elevations_rad: np.ndarray  # the beam table (its span is the vertical field of view)
    ground_cut_m: float
    min_rings: int
    max_range_m: float
    horizontal_fov_rad: float  # 2 pi for a spinning lidar
    fov_center_rad: float  # centre of the horizontal field of view in S
    min_range_m: float = 0.0

    def detects(self, X_WS: RigidTransform, xy: np.ndarray, height_m: float) -> np.ndarray:
        """Per phantom standing on ground point xy (N, 2): it is inside the horizontal field of
        view, and at least ``min_rings`` beams cross it between the ground cut and its top
        within the lidar's range. A beam of elevation e crosses the phantom's vertical axis
        where e lies between the elevations (in S) of its ground-cut point and its top."""
        if height_m <= self.ground_cut_m:
            return np.zeros(len(xy), bool)
        cut_S = _in_sensor_frame(X_WS, xy, self.ground_cut_m)
        top_S = _in_sensor_frame(X_WS, xy, height_m)
        centre_S = _in_sensor_frame(X_WS, xy, 0.5 * height_m)
        lo = np.minimum(_elevation(cut_S), _elevation(top_S))[:, None]
        hi = np.maximum(_elevation(cut_S), _elevation(top_S))[:, None]
        e = np.asarray(self.elevations_rad, float)[None, :]
        slant = np.hypot(centre_S[:, 0], centre_S[:, 1])[:, None] / np.cos(e)  # range along each beam
        crosses = (e >= lo - 1e-12) & (e <= hi + 1e-12) & (slant >= self.min_range_m) & (slant <= self.max_range_m)
        in_fov = in_horizontal_sector(centre_S, self.fov_center_rad, self.horizontal_fov_rad)
        return in_fov & (np.sum(crosses, axis=1) >= self.min_rings)


@dc.dataclass(frozen=True)
class CameraCoverage:
    X_BS: RigidTransform  # camera frame C: x right, y down, z forward
    tan_half_h: float
    tan_half_v: float
    max_range_m: float

    def detects(self, X_WS: RigidTransform, xy: np.ndarray, height_m: float) -> np.ndarray:
        """Per phantom standing on xy (N, 2): its centre inside the frustum and the depth range."""
        centre_S = _in_sensor_frame(X_WS, xy, 0.5 * height_m)
        z = centre_S[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return (
                (z > 0.1)
                & (np.abs(centre_S[:, 0] / z) <= self.tan_half_h)
                & (np.abs(centre_S[:, 1] / z) <= self.tan_half_v)
                & (z <= self.max_range_m)
            )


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


def static_scene_poses(raycaster) -> dict:
    """Poses for ``raycaster.cast`` that put every moving body out of the way: a cast against
    the static scene alone."""
    return {f: _OUT_OF_THE_WAY for f in raycaster.dynamic_frames}


def observed_points(raycaster, X_WB: RigidTransform, coverages, xy: np.ndarray, height_m: float) -> np.ndarray:
    """Which ground points (N, 2) some sensor (coverages, mounted at X_BS on a body at X_WB) sees
    and could detect a phantom at. Only the static scene hides a lane (a moving body would be
    seen itself), so the sight line is cast against the static scene alone: a wall behind a
    moving body still hides what is behind the wall."""
    return observed_by_each(raycaster, X_WB, coverages, xy, height_m, each=False).any(axis=0)


def observed_by_each(
    raycaster, X_WB: RigidTransform, coverages, xy: np.ndarray, height_m: float, each: bool = True
) -> np.ndarray:
    """(coverages, N): which ground points each sensor sees and could detect a phantom at (with
    ``each`` False a point one sensor sees is not cast again for the next: only their union is
    exact)."""
    target = np.column_stack([xy, np.full(len(xy), 0.5 * height_m)])
    static_only = static_scene_poses(raycaster)
    out = np.zeros((len(coverages), len(xy)), bool)
    for i, cov in enumerate(coverages):
        X_WS = X_WB @ cov.X_BS
        o = X_WS.translation()
        idx = np.flatnonzero(cov.detects(X_WS, xy, height_m) & (True if each else ~out.any(axis=0)))
        if len(idx) == 0:
            continue
        d = target[idx] - o
        dist = np.linalg.norm(d, axis=1)
        hits = raycaster.cast(o[None, :], d / dist[:, None], static_only)
        out[i, idx[hits.t_hit >= dist - 0.05]] = True
    return out


def _visible_length(s: np.ndarray, seen: np.ndarray) -> float:
    """Arc length of the first sample not observed (the whole lane when all are)."""
    hidden = np.flatnonzero(~seen)
    return float(s[hidden[0]]) if len(hidden) else float(s[-1])


def fixed_sensor_visible_lengths(approaches, raycaster, coverages, spacing_m: float = 0.25) -> np.ndarray:
    """Visible length of each approach from world-fixed sensors (the pole camera; each coverage's
    X_BS is its pose in the world): along the lane from the conflict point to the first point
    outside their frustum or depth range, or hidden from them by the static scene."""
    out = []
    for a in approaches:
        s, xy, h = _lane_samples(a, spacing_m)
        out.append(_visible_length(s, observed_points(raycaster, RigidTransform(), coverages, xy, h)))
    return np.asarray(out)


# A sensor whose newest data was captured longer ago than this many of its periods is silent
# (blacked out, frozen, or its rate degraded): it vouches for nothing until it speaks again. A
# scan is stamped at its start and handed on when complete, so a healthy one is under 2 old.
SILENT_AFTER_PERIODS = 3.0


@dc.dataclass(frozen=True)
class SensorHeartbeat:
    """Which sensor data a coverage stands on: an input ``data_<name>`` (a LidarScan-layout
    message, whose ``stamp`` is its capture time) and the sensor's period."""

    name: str
    period_s: float

    @property
    def silent_after_s(self) -> float:
        return SILENT_AFTER_PERIODS * self.period_s


class LaneVisibility:
    """How much of each hidden approach a rover's sensors see from a pose: the occlusion
    monitor's geometry, apart from the Drake system, so that an analysis may keep it after the
    diagram is released (lbdrake safe-speed). ``coverages`` and ``channel_names`` as
    OcclusionMonitor takes them."""

    def __init__(self, approaches, raycaster, coverages, channel_names, spacing_m: float):
        self._rc = raycaster
        self._coverages = list(coverages)
        self._names = list(channel_names)
        self._samples = [_lane_samples(a, spacing_m) for a in approaches]

    @property
    def coverages(self) -> list:
        return list(self._coverages)

    @property
    def channel_names(self) -> list[str]:
        """Per coverage (the order of ``channel_visible_length``'s entries): whose latency its
        detections have (perception/pipeline_latency.py's channel names)."""
        return list(self._names)

    def visible_lengths_from(self, X_WB: RigidTransform, height_m: float | None = None, coverages=None) -> np.ndarray:
        """What ``visible_length`` outputs with the rover at X_WB, for a phantom of ``height_m``
        (default: each approach's own); ``coverages``: a subset of the rover's sensors (default
        all). What lbdrake safe-speed draws along the path (analysis/safe_speed.py)."""
        return self.channel_visible_lengths_from(X_WB, height_m, coverages)[0]

    def channel_visible_lengths_from(
        self, X_WB: RigidTransform, height_m: float | None = None, coverages=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(per approach: the sensors' together, (approaches, coverages): each one's alone) with
        the rover at X_WB, for a phantom of ``height_m`` (default: each approach's own)."""
        coverages = self._coverages if coverages is None else list(coverages)
        union, each = [], []
        for s, xy, h in self._samples:
            seen = observed_by_each(self._rc, X_WB, coverages, xy, h if height_m is None else height_m)
            union.append(_visible_length(s, seen.any(axis=0)))
            each.append([_visible_length(s, row) if row.any() else 0.0 for row in seen])
        if not union:
            return np.zeros(1), np.zeros((1, max(1, len(coverages))))
        return np.asarray(union), np.asarray(each).reshape(len(union), len(coverages))


class OcclusionMonitor(LeafSystem):
    """Input ``query`` (and ``data_<name>`` per heartbeat). Outputs ``visible_length`` (m, one
    per approach: what the sensors together vouch for), ``channel_visible_length`` (m, per
    approach then per coverage, approach-major: what each sensor alone vouches for, 0 while it
    is silent; the caution times a phantom's detection by the channel that sees it first) and
    ``silent_sensors`` (1 per coverage whose sensor is silent, else 0).

    A coverage counts only while its sensor speaks: ``heartbeats`` (aligned with ``coverages``,
    None for a coverage taken on trust) name the data it stands on. A lidar blacked out or
    frozen then vouches for nothing, and the cautious policies slow to what the remaining
    sensors can vouch for. ``channel_names`` (aligned with ``coverages``; default "lidar" for a
    LidarCoverage, "stereo" for a CameraCoverage) say whose latency each one's detections have."""

    def __init__(
        self,
        approaches,
        raycaster,
        ego_frame_id,
        coverages,
        rate_hz: float = 10.0,
        spacing_m: float = 0.25,
        heartbeats=None,
        channel_names=None,
        name: str = "occlusion_monitor",
    ):
        super().__init__()
        self.set_name(name)
        self._ego = ego_frame_id
        coverages = list(coverages)
        self._heartbeats = list(heartbeats) if heartbeats is not None else [None] * len(coverages)
        if len(self._heartbeats) != len(coverages):
            raise ValueError(f"{len(self._heartbeats)} heartbeats for {len(coverages)} coverages")
        names = (
            list(channel_names)
            if channel_names is not None
            else ["lidar" if isinstance(c, LidarCoverage) else "stereo" for c in coverages]
        )
        if len(names) != len(coverages):
            raise ValueError(f"{len(names)} channel names for {len(coverages)} coverages")
        self._lanes = LaneVisibility(approaches, raycaster, coverages, names, spacing_m)
        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._data = [
            None
            if hb is None
            else self.DeclareAbstractInputPort(f"data_{hb.name}", AbstractValue.Make(LidarScan.empty(hb.name)))
            for hb in self._heartbeats
        ]
        n = max(1, len(approaches))
        self._xd = self.DeclareDiscreteState(np.zeros(n))
        self._per_channel = self.DeclareDiscreteState(np.zeros(n * max(1, len(coverages))))
        self._silent = self.DeclareDiscreteState(np.zeros(len(coverages)))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("visible_length", self._xd)
        self.DeclareStateOutputPort("channel_visible_length", self._per_channel)
        self.DeclareStateOutputPort("silent_sensors", self._silent)

    @property
    def lanes(self) -> LaneVisibility:
        """The geometry of what the sensors see of each approach (kept after the diagram)."""
        return self._lanes

    def visible_lengths_from(self, X_WB: RigidTransform, height_m: float | None = None, coverages=None) -> np.ndarray:
        """LaneVisibility.visible_lengths_from."""
        return self._lanes.visible_lengths_from(X_WB, height_m, coverages)

    def channel_visible_lengths_from(
        self, X_WB: RigidTransform, height_m: float | None = None, coverages=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """LaneVisibility.channel_visible_lengths_from."""
        return self._lanes.channel_visible_lengths_from(X_WB, height_m, coverages)

    @property
    def coverages(self) -> list:
        return self._lanes.coverages

    @property
    def channel_names(self) -> list[str]:
        return self._lanes.channel_names

    def silent(self, context) -> np.ndarray:
        """Per coverage: is its sensor silent now (its newest data too old)?"""
        t = context.get_time()
        return np.array(
            [
                port is not None and t - port.Eval(context).stamp > hb.silent_after_s
                for port, hb in zip(self._data, self._heartbeats)
            ],
            bool,
        )

    def _update(self, context, discrete_state):
        silent = self.silent(context)
        X_WB = self._query.Eval(context).GetPoseInWorld(self._ego)
        coverages = self._lanes.coverages
        speaking = [c for c, quiet in zip(coverages, silent) if not quiet]
        union, each = self.channel_visible_lengths_from(X_WB, coverages=speaking)
        per_channel = np.zeros((len(union), max(1, len(coverages))))
        per_channel[:, np.flatnonzero(~silent)] = each[:, : int(np.sum(~silent))]
        discrete_state.get_mutable_vector(self._xd).SetFromVector(union)
        discrete_state.get_mutable_vector(self._per_channel).SetFromVector(per_channel.ravel())
        discrete_state.get_mutable_vector(self._silent).SetFromVector(silent.astype(float))


def pole_camera_lane_coverage(camera, approaches, raycaster) -> list[float]:
    """How far along each hidden approach the pole camera sees (its frustum, depth range and the
    walls): what its V2I data vouches for. ``camera`` is the InfrastructureCameraConfig;
    ``raycaster`` mirrors the static scene."""
    from lbdrake.sensors.infrastructure_camera import camera_pose

    tan_h = math.tan(math.radians(camera.hfov_deg) / 2)
    coverage = CameraCoverage(camera_pose(camera), tan_h, tan_h * camera.height / camera.width, camera.max_range_m)
    return list(fixed_sensor_visible_lengths(approaches, raycaster, [coverage]))
