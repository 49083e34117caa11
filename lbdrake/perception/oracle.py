"""Oracle perception: ground truth filtered by what the configured sensors could see.

This is a labelled *reference*, not the realistic stack. Each capture tests, by ray casting
against the scene (so walls really occlude), which bodies a sensor has a line of sight to:

* ``onboard`` (every policy): the rover's lidar — sample points on each body's collision shapes
  within its range, inside its horizontal field of view (the sector around ``fov_center_deg``
  in the sensor frame: 120 degrees ahead for a Livox HAP) and its vertical one (the beam
  table's span), with the first hit on that body;
* ``camera`` (policy ``connected``): the pole camera — moving bodies inside its view frustum,
  within range, in line of sight; delivered after the camera's processing time (the V2I link,
  a block of its own, adds its latency).

A capture taken at t is delivered at t + latency. The ``obstacles`` output holds, per channel,
the newest delivered capture; ``observable`` flags, per agent, whether the newest capture of any
channel (before latency) saw it, and ``first_observed_s`` the time of the first capture that
did, for the response-time metric.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import QueryObject
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError
from lbdrake.geometry.camera import camera_rotation
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.perception.occlusion_monitor import in_horizontal_sector


@dc.dataclass
class OracleConfig:
    # The rover's lidar pipeline: capture rate and the latency from a capture to a confirmed
    # obstacle. 0: the sensor stack's -- the first lidar's scan rate; the detector's processing
    # plus the scans its tracker needs to confirm a track and trust its velocity
    # ((confirm_hits - 1 + velocity_checks) scan periods): 10 Hz and 0.3 s for the VLP-16, 20 Hz
    # and 0.2 s for the Pandar40. A modelled 10 Hz pipeline behind a 20 Hz lidar would brake a
    # tenth of a second late.
    onboard_rate_hz: float = 0.0
    onboard_latency_s: float = 0.0
    # The detector removes returns below this height as ground, then needs returns from
    # lidar_min_rings beams on what is left of an object (fewer look like curbs or clutter).
    # On the 0.15 m RC car at most two VLP-16 rings survive from the rover's mount at any
    # distance: the "faint, curved line segment" that seed 003 §2.1.2 could not classify.
    # With its foam block it shows three or more from about 3 m in.
    lidar_ground_clearance_m: float = 0.1
    lidar_min_rings: int = 3
    # Camera-side detection and tracking time; the V2I latency comes on top.
    camera_processing_s: float = 0.05
    # True: the rover's stereo camera too, where it has one -- a moving body counts as seen
    # onboard when the lidar rule holds or some visible point of it above the ground clearance
    # lies inside the left camera's frustum and depth range (its SGBM points reach the same
    # detector). False (default): the lidar rule alone, seed 003's reading of its onboard failure
    # ("the lidar never saw it"), on which the reproduced tables and the README's sweeps stand;
    # the sensor stack's stereo camera then sees more than the reference credits.
    model_stereo: bool = False
    # Spacing of the visibility sample points on large faces.
    sample_spacing_m: float = 0.25

    def resolved(self, lidar_rate_hz: float, detector) -> "OracleConfig":
        """This config with the onboard pipeline's 0s replaced by the sensor stack's (the first
        lidar's scan rate ``lidar_rate_hz``; the ObstacleDetectorConfig ``detector``)."""
        rate = self.onboard_rate_hz or lidar_rate_hz
        latency = self.onboard_latency_s or (
            detector.processing_latency_s + detector.tracker.detections_to_trust / lidar_rate_hz
        )
        return dc.replace(self, onboard_rate_hz=rate, onboard_latency_s=latency)

    def validate(self, prefix: str = "oracle") -> None:
        if self.lidar_min_rings < 1:
            raise ScenarioError(f"field '{prefix}.lidar_min_rings': must be >= 1")
        for name in ("sample_spacing_m",):
            if not getattr(self, name) > 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be > 0, got {getattr(self, name)}")
        if not self.onboard_rate_hz >= 0:
            raise ScenarioError(
                f"field '{prefix}.onboard_rate_hz': > 0 Hz, or 0 for the lidar's scan rate, got {self.onboard_rate_hz}"
            )
        for name in ("onboard_latency_s", "camera_processing_s", "lidar_ground_clearance_m"):
            if not getattr(self, name) >= 0:
                raise ScenarioError(f"field '{prefix}.{name}': must be >= 0, got {getattr(self, name)}")


@dc.dataclass
class OracleTarget:
    """A body the oracle may report. Sample points and footprint are in the body frame B."""

    id: int
    name: str
    frame_id: object  # the body's frame: sample points and footprint are in it
    body_index: int  # into the plant's body spatial velocities
    samples_B: np.ndarray  # (K, 3) points on the body's collision shapes
    footprint_center_B: tuple[float, float]
    half_extents: tuple[float, float]
    static: bool
    # Frames of every geometry that belongs to the target (the body and bodies welded to it,
    # e.g. the RC car's foam block): a ray that first hits any of them sees the target.
    frame_ids: frozenset = frozenset()
    # Per sample, the index of its vertical column (samples with the same x, y in B).
    columns: np.ndarray = dc.field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    z_range: tuple = (0.0, math.inf)  # bottom and top of the body (world z at rest)

    def __post_init__(self):
        if len(self.columns) != len(self.samples_B):
            keys = np.round(self.samples_B[:, :2] / 0.005).astype(np.int64)
            _, self.columns = np.unique(keys, axis=0, return_inverse=True)
            self.columns = self.columns.ravel()


class OraclePerception(LeafSystem):
    """Inputs: ``query`` (SceneGraph QueryObject), ``body_spatial_velocities`` (plant).
    Outputs: ``obstacles`` (ObstacleList), ``observable`` (one flag per dynamic target)."""

    def __init__(
        self,
        config: OracleConfig,
        raycaster_onboard,
        targets: list[OracleTarget],
        ego_frame_id,
        X_BS: RigidTransform,
        beam_elevations_deg,
        lidar_range_m: float,
        lidar_min_range_m: float,
        horizontal_fov_deg: float,
        fov_center_deg: float,
        camera=None,
        raycaster_camera=None,
        camera_latency_s: float = 0.0,
        report_onboard: bool = True,
        stereo=None,
        name: str = "oracle_perception",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._rc_onboard = raycaster_onboard
        self._rc_camera = raycaster_camera
        self._targets = targets
        self._dynamic_targets = [t for t in targets if not t.static]
        self._ego_frame = ego_frame_id
        self._X_BS = X_BS
        self._camera = camera
        self._latency = {"onboard": config.onboard_latency_s, "camera": camera_latency_s + config.camera_processing_s}
        self._beams = np.sort(np.radians(beam_elevations_deg))
        self._lidar_range = lidar_range_m
        self._lidar_min_range = lidar_min_range_m
        self._lidar_hfov = math.radians(horizontal_fov_deg)
        self._lidar_fov_center = math.radians(fov_center_deg)
        # With sensor perception the onboard channel only feeds the metrics (what the lidar
        # could have seen), not the obstacles output.
        self._report_onboard = report_onboard
        self._owner_tables = {}
        self._tan_min = math.tan(self._beams[0])
        self._tan_max = math.tan(self._beams[-1])
        self._set_cameras(stereo, camera)
        self._declare_ports_and_events(config, camera)

    def _set_cameras(self, stereo, camera) -> None:
        # The rover's stereo camera (a StereoCameraConfig), for moving bodies; None: not modelled.
        self._stereo = stereo
        if stereo is not None:
            self._X_BC_stereo = stereo.X_BC_left()
            self._stereo_tan = (
                math.tan(math.radians(stereo.hfov_deg) / 2),
                math.tan(math.radians(stereo.vfov_deg) / 2),
            )
        if camera is not None:
            self._X_WC = RigidTransform(
                camera_rotation(camera.position, camera.look_at), np.asarray(camera.position, float)
            )
            self._tan_h = math.tan(math.radians(camera.hfov_deg) / 2)
            self._tan_v = self._tan_h * camera.height / camera.width

    def _declare_ports_and_events(self, config: OracleConfig, camera) -> None:
        self._query = self.DeclareAbstractInputPort("query", AbstractValue.Make(QueryObject()))
        self._velocities = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()])
        )
        # State per channel: newest captures not yet superseded by a delivered one.
        self._captures = self.DeclareAbstractState(AbstractValue.Make(_Captures()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.onboard_rate_hz, 0.0, self._capture_onboard)
        if camera is not None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / camera.rate_hz, 0.0, self._capture_camera)
        self.DeclareForcedUnrestrictedUpdateEvent(self._capture_all)
        self.DeclareAbstractOutputPort(
            "obstacles",
            lambda: AbstractValue.Make(ObstacleList()),
            self._calc_obstacles,
            prerequisites_of_calc={self.time_ticket(), self.xa_ticket()},
        )
        # The camera channel alone (for the V2I link to carry, when the camera is modelled here).
        self.DeclareAbstractOutputPort(
            "camera_obstacles",
            lambda: AbstractValue.Make(ObstacleList()),
            self._calc_camera_obstacles,
            prerequisites_of_calc={self.time_ticket(), self.xa_ticket()},
        )
        self.DeclareVectorOutputPort(
            "observable",
            max(1, len(self._dynamic_targets)),
            self._calc_observable,
            prerequisites_of_calc={self.xa_ticket()},
        )
        self.DeclareVectorOutputPort(
            "first_observed_s",
            max(1, len(self._dynamic_targets)),
            self._calc_first_observed,
            prerequisites_of_calc={self.xa_ticket()},
        )

    @property
    def targets(self) -> list[OracleTarget]:
        return list(self._targets)

    @property
    def dynamic_target_names(self) -> list[str]:
        return [t.name for t in self._dynamic_targets]

    @property
    def target_names(self) -> list[str]:
        """Names of all targets, indexed by obstacle id."""
        return [t.name for t in self._targets]

    # -- visibility ------------------------------------------------------------------------------

    def _target_poses(self, query):
        poses = {}
        for frame in self._rc_onboard.dynamic_frames + (
            self._rc_camera.dynamic_frames if self._rc_camera is not None else []
        ):
            poses[frame] = query.GetPoseInWorld(frame)
        return poses

    def _visible_samples(self, raycaster, X_WS: RigidTransform, targets, poses, query, in_fov):
        """Per target: its sample points in the world frame and which of them pass ``in_fov`` and
        are in line of sight (the first hit along the ray is on that target)."""
        out = []
        if not targets:
            return out
        p_WSo = X_WS.translation()
        chunks = []
        for t in targets:
            X_WB = query.GetPoseInWorld(t.frame_id)
            chunks.append((X_WB.rotation().matrix() @ t.samples_B.T).T + X_WB.translation())
        p_W = np.concatenate(chunks)
        owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(chunks)])
        delta = p_W - p_WSo
        dist = np.linalg.norm(delta, axis=1)
        ok = (dist > 1e-6) & in_fov(delta @ X_WS.rotation().matrix(), dist)
        idx = np.flatnonzero(ok)
        if len(idx):
            hits = raycaster.cast(p_WSo[None, :], delta[idx] / dist[idx, None], poses)
            # Which target each hit geometry belongs to (-1: none of them).
            hit_owner = self._geometry_owner(raycaster, targets)[hits.geometry]
            ok[idx] = (hit_owner == owner[idx]) & (hits.t_hit <= dist[idx] + 0.01)
        for k, c in enumerate(chunks):
            out.append((c, ok[owner == k]))
        return out

    def _geometry_owner(self, raycaster, targets) -> np.ndarray:
        """Per raycaster geometry index (and -1 for a miss, the last entry), the index of the
        target in ``targets`` it belongs to, or -1. Cached per (raycaster, target list)."""
        key = (id(raycaster), tuple(t.id for t in targets))
        table = self._owner_tables.get(key)
        if table is None:
            by_frame = {f: k for k, t in enumerate(targets) for f in t.frame_ids}
            table = np.array([by_frame.get(g.frame_id, -1) for g in raycaster.geometries] + [-1])
            self._owner_tables[key] = table
        return table

    def _rings_on(self, X_WS: RigidTransform, target: OracleTarget, p_W: np.ndarray, seen: np.ndarray) -> int:
        """Number of lidar beams that hit the visible part of a body above the ground clearance:
        per vertical column of samples (same x, y), the beams whose elevation lies within the
        column's visible span."""
        seen = seen & (p_W[:, 2] >= self._config.lidar_ground_clearance_m)
        if not np.any(seen):
            return 0
        d_S = (p_W[seen] - X_WS.translation()) @ X_WS.rotation().matrix()
        el = np.arctan2(d_S[:, 2], np.hypot(d_S[:, 0], d_S[:, 1]))
        col = target.columns[seen]
        lo = np.full(target.columns.max() + 1, np.inf)
        hi = np.full_like(lo, -np.inf)
        np.minimum.at(lo, col, el)
        np.maximum.at(hi, col, el)
        used = np.isfinite(lo)
        inside = (self._beams[None, :] >= lo[used, None] - 1e-9) & (self._beams[None, :] <= hi[used, None] + 1e-9)
        return int(np.count_nonzero(inside.any(axis=0)))

    def _lidar_fov(self, d_S, dist):
        """Inside the lidar's range, its beam table's elevation span and its horizontal sector."""
        horiz = np.hypot(d_S[:, 0], d_S[:, 1])
        tan_el = d_S[:, 2] / np.maximum(horiz, 1e-9)
        return (
            (dist >= self._lidar_min_range)
            & (dist <= self._lidar_range)
            & (tan_el >= self._tan_min)
            & (tan_el <= self._tan_max)
            & in_horizontal_sector(d_S, self._lidar_fov_center, self._lidar_hfov)
        )

    def _stereo_fov(self, d_C, dist):
        """Inside the stereo camera's frustum and depth range (camera frame: z forward)."""
        z = d_C[:, 2]
        return _in_frustum(d_C, *self._stereo_tan) & (z >= self._stereo.min_depth_m) & (z <= self._stereo.max_depth_m)

    def _stereo_sees(self, X_WB: RigidTransform, poses, query) -> dict:
        """Target id -> whether the stereo camera sees a point of that moving body above the
        ground clearance."""
        if self._stereo is None:
            return {}
        per_target = self._visible_samples(
            self._rc_onboard, X_WB @ self._X_BC_stereo, self._dynamic_targets, poses, query, self._stereo_fov
        )
        cut = self._config.lidar_ground_clearance_m
        return {t.id: bool(np.any(seen & (p[:, 2] >= cut))) for t, (p, seen) in zip(self._dynamic_targets, per_target)}

    def _camera_fov(self, d_C, dist):
        return _in_frustum(d_C, self._tan_h, self._tan_v) & (dist <= self._camera.max_range_m)

    def _report(self, targets, flags, query, velocities, source, t) -> tuple:
        out = []
        for tgt, seen in zip(targets, flags):
            if not seen:
                continue
            X_WB = query.GetPoseInWorld(tgt.frame_id)
            c_B = np.array([*tgt.footprint_center_B, 0.0])
            p = X_WB @ c_B
            yaw = _yaw_of(X_WB)
            v = (0.0, 0.0)
            if not tgt.static:
                V = velocities[tgt.body_index].translational()
                v = (float(V[0]), float(V[1]))
            out.append(
                Obstacle(
                    id=tgt.id,
                    name=tgt.name,
                    source=source,
                    stamp=t,
                    p_W=(float(p[0]), float(p[1])),
                    yaw=yaw,
                    half_extents=tgt.half_extents,
                    v_W=v,
                    static=tgt.static,
                    z_range=tgt.z_range,
                )
            )
        return tuple(out)

    def _capture_onboard(self, context, state):
        query = self._query.Eval(context)
        velocities = self._velocities.Eval(context)
        poses = self._target_poses(query)
        X_WB = query.GetPoseInWorld(self._ego_frame)
        X_WS = X_WB @ self._X_BS
        per_target = self._visible_samples(self._rc_onboard, X_WS, self._targets, poses, query, self._lidar_fov)
        need = self._config.lidar_min_rings
        stereo = self._stereo_sees(X_WB, poses, query)
        flags = [
            self._rings_on(X_WS, t, p, seen) >= need or stereo.get(t.id, False)
            for t, (p, seen) in zip(self._targets, per_target)
        ]
        obs = self._report(self._targets, flags, query, velocities, "lidar", context.get_time())
        seen = tuple(t.id for t, f in zip(self._targets, flags) if f and not t.static)
        self._store(context, state, "onboard", obs, seen)

    def _capture_camera(self, context, state):
        query = self._query.Eval(context)
        velocities = self._velocities.Eval(context)
        poses = self._target_poses(query)
        per_target = self._visible_samples(
            self._rc_camera, self._X_WC, self._dynamic_targets, poses, query, self._camera_fov
        )
        flags = [bool(np.any(seen)) for _, seen in per_target]
        obs = self._report(self._dynamic_targets, flags, query, velocities, "camera", context.get_time())
        seen = tuple(t.id for t, f in zip(self._dynamic_targets, flags) if f)
        self._store(context, state, "camera", obs, seen)

    def _capture_all(self, context, state):
        """Forced update (tests, stepping by hand): a capture on every channel now."""
        self._capture_onboard(context, state)
        if self._camera is not None:
            self._capture_camera(context, state)

    def _store(self, context, state, channel, obs, seen):
        # Read the state being updated, not the context: simultaneous captures of both channels
        # run in one update and each must see the other's changes.
        slot = state.get_mutable_abstract_state(self._captures)
        old = slot.get_value()
        t = context.get_time()
        latency = self._latency[channel]
        # Keep the newest capture already delivered at t plus everything still in flight.
        kept = [c for c in old.pending.get(channel, ()) if c[0] + latency > t]
        delivered = [c for c in old.pending.get(channel, ()) if c[0] + latency <= t]
        if delivered:
            kept.insert(0, delivered[-1])
        kept.append((t, obs))
        pending = dict(old.pending)
        pending[channel] = tuple(kept)
        seen_now = dict(old.seen)
        seen_now[channel] = seen
        first = dict(old.first_seen)
        for i in seen:
            first.setdefault(i, t)
        slot.set_value(_Captures(pending, seen_now, first))

    # -- outputs -----------------------------------------------------------------------------------

    def _calc_obstacles(self, context, output):
        # The camera channel leaves by camera_obstacles (the V2I link carries it on).
        output.set_value(ObstacleList(self._newest_ready(context, "onboard") if self._report_onboard else ()))

    def _calc_camera_obstacles(self, context, output):
        # Stamped with its capture time, so that an empty list says how old it is too.
        stamp, obs = self._newest_capture(context, "camera")
        output.set_value(ObstacleList(obs, stamp=stamp))

    def _newest_ready(self, context, channel: str) -> tuple:
        """The channel's newest capture whose latency has passed (empty before the first)."""
        return self._newest_capture(context, channel)[1]

    def _newest_capture(self, context, channel: str) -> tuple[float | None, tuple]:
        """(capture time, obstacles) of the channel's newest capture whose latency has passed
        ((None, ()) before the first)."""
        items = context.get_abstract_state(self._captures).get_value().pending.get(channel, ())
        t = context.get_time()
        ready = [(stamp, obs) for (stamp, obs) in items if stamp + self._latency[channel] <= t + 1e-9]
        return (ready[-1][0], tuple(ready[-1][1])) if ready else (None, ())

    def _calc_first_observed(self, context, output):
        first = context.get_abstract_state(self._captures).get_value().first_seen
        values = [first.get(t.id, np.inf) for t in self._dynamic_targets]
        output.SetFromVector(values if values else [np.inf])

    def _calc_observable(self, context, output):
        captures = context.get_abstract_state(self._captures).get_value()
        seen = set()
        for ids in captures.seen.values():
            seen.update(ids)
        flags = [1.0 if t.id in seen else 0.0 for t in self._dynamic_targets]
        output.SetFromVector(flags if flags else [0.0])


def _in_frustum(d_C: np.ndarray, tan_h: float, tan_v: float) -> np.ndarray:
    """Per direction (N, 3) in a camera frame C (x right, y down, z forward): in front of the
    camera and inside its horizontal and vertical field of view (tangents of the half angles)."""
    z = d_C[:, 2]
    zs = np.maximum(z, 1e-9)
    return (z > 0) & (np.abs(d_C[:, 0] / zs) <= tan_h) & (np.abs(d_C[:, 1] / zs) <= tan_v)


def _yaw_of(X: RigidTransform) -> float:
    R = X.rotation().matrix()
    return math.atan2(R[1, 0], R[0, 0])


@dc.dataclass(frozen=True)
class _Captures:
    """Oracle state; never mutated in place (each update stores a new one)."""

    pending: dict = dc.field(default_factory=dict)  # channel -> ((stamp, obstacles), ...)
    seen: dict = dc.field(default_factory=dict)  # channel -> ids seen in the newest capture
    first_seen: dict = dc.field(default_factory=dict)  # id -> time of the first capture that saw it

    def __deepcopy__(self, memo):
        return self
