"""The rover's collision-aware controller: path following, cruise speed, braking on obstacles.

* Path following: pure pursuit on the rover's path.
* Obstacles at rest (static, or slower than ``at_rest_speed_mps``): the free distance along the path to the first obstacle footprint that the
  rover's corridor meets; when it shrinks to the stopping distance plus ``stop_margin_m`` the
  rover brakes at full deceleration and halts about ``stop_margin_m`` in front of it.
* Moving obstacles: the rover (along its path at its current speed) and each obstacle
  (constant velocity from its capture time) are predicted over ``horizon_s``; a risk exists when
  the predicted centres come closer than both footprint radii plus ``safety_distance_m`` (seed 003
  eq. 2, Euclidean distance of predicted positions).
* Stop or go (``Decision``): for a risk whose predicted path crosses the rover's (``crossing``),
  the controller compares (a) stopping short of the conflict zone — the stretch of its path where
  its footprint comes within ``safety_distance_m`` of the agent's swept lane — with
  ``stopping_need`` (stop margin included), and (b) clearing it — its rear past the lane's far
  edge — at least ``go_margin_s`` before the agent's earliest arrival (within ``safety_distance_m``
  of the rover's corridor, prediction sigma included), at its speed or accelerating up to cruise.
  (a) feasible: it stops short (slows while the conflict is further away than the time needed to
  stop plus ``slow_margin_s`` and stopping short stays feasible for another control period, else
  stops); stopping short holds whatever the agent does next, so it is preferred when both are
  feasible. Only (b): it drives on without braking (braking would leave it standing in the
  agent's lane). Neither: full braking (the lowest impact speed), reported. A risk that does not
  cross (an agent alongside, ahead or oncoming) slows or stops by time to conflict as above.
* Hysteresis: the mode only relaxes after ``resume_clear_s`` without the risk that set it (not
  when going through: holding a stop there would stop the rover in the agent's lane).
* Memory: obstacles that leave the input are kept for ``obstacle_memory_s`` (moving ones predicted
  at constant velocity); one is kept for good only when it has been seen at the same place in
  ``static_min_observations`` inputs spanning ``static_min_span_s`` and is known to be at rest.
  A remembered obstacle at rest is forgotten at once when its sensor sees through it: a later
  input of the same source reports something farther along a sight line that passes through the
  remembered footprint within its height span (free-space evidence, like a costmap's ray-trace
  clearing). A low object below the lowest beam close in is not seen through — the beams pass over
  it — and stays remembered.

Modes (``Mode``): cruise, slow, stop. The threat is an obstacle id, or one of ``ThreatMarker``
(none, the end of the path, a phantom behind an occlusion). ``ControllerStatus`` names the
``status`` output's fields; ``ControllerState`` the discrete state's.
"""

import dataclasses as dc
import enum
import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem, ValueProducer

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.caution import (
    Phantom,
    RoverLimits,
    caution_limit,
    detection_delay_s,
    lane_vouched_m,
    time_to_drive,
)
from lbdrake.control.path import Path, pure_pursuit_steer
from lbdrake.errors import ScenarioError
from lbdrake.messages import Obstacle, ObstacleList


class Mode(enum.IntEnum):
    """What the controller does; ordered: a higher mode is more restrictive."""

    CRUISE = 0
    SLOW = 1
    STOP = 2


class ThreatMarker(enum.IntEnum):
    """Threat ids that are not obstacles (obstacle ids are >= 0)."""

    NONE = -1
    GOAL = -2  # the end of the path
    CAUTION = -3  # a phantom agent behind an occlusion


class Decision(enum.IntEnum):
    """Stop or go for a moving threat whose path crosses the rover's (``ControllerStatus.decision``)."""

    NONE = 0  # no crossing threat: no decision (time to conflict rules, if a risk exists)
    STOP_SHORT = 1  # it can stop short of the conflict zone with margin: it does
    GO_THROUGH = 2  # it cannot, but clears the zone ahead of the agent with margin: no braking
    NEITHER = 3  # neither is feasible: full braking (the lowest impact speed)


# The ``status`` output: mode, threat id, free distance along the path (m), minimum predicted gap
# (m), threat treated as at rest (0/1: also when only within its velocity uncertainty), where the
# threat is (x, y), threat known to stand still (0/1: what the rover may wait for for good), and
# the stop-or-go decision for the threat (``Decision``; 0 when no crossing threat was assessed).
ControllerStatus = namedview(
    "ControllerStatus",
    [
        "mode",
        "threat_id",
        "free_distance_m",
        "min_predicted_gap_m",
        "threat_at_rest",
        "threat_x",
        "threat_y",
        "threat_stays",
        "decision",
        "threat_stamp_s",
    ],
)
# The discrete state: the command, the status fields and when the current mode was last demanded.
ControllerState = namedview(
    "ControllerState",
    [
        "accel",
        "steer",
        "mode",
        "threat_id",
        "free_distance_m",
        "min_gap_m",
        "last_demanded_s",
        "threat_at_rest",
        "threat_x",
        "threat_y",
        "threat_stays",
        "decision",
        "threat_stamp_s",
        "creep_hold",
    ],
)

# Below this crossing angle (sin 0.25: about 15 deg) an agent moves along the rover's path
# (alongside, ahead, oncoming), not across it: there is no lane to stop short of or to clear.
_MIN_CROSSING_SIN = 0.25
# Arc-length step of the conflict-zone search (edges are interpolated between samples).
_ZONE_STEP_M = 0.02
# Below this speed the rover stands: outside the conflict zone, it has stopped short.
_STANDSTILL_MPS = 0.05
# A sight line counts as passing through a remembered footprint when it runs at least this far
# inside it (not a graze of a corner).
_MIN_SEE_THROUGH_M = 0.05


@dc.dataclass
class ControllerConfig:
    rate_hz: float = 50.0
    lookahead_m: float = 0.8
    speed_gain_per_s: float = 2.0
    # Comfortable acceleration / deceleration for speed changes outside emergencies.
    comfort_accel_mps2: float = 1.0
    # Distance kept in front of static obstacles when stopping for them.
    stop_margin_m: float = 0.6
    # Extra half-width of the corridor the rover checks for static obstacles.
    corridor_margin_m: float = 0.15
    # Seed 003 eq. 2 threshold, on top of both footprint radii.
    safety_distance_m: float = 0.3
    horizon_s: float = 3.0
    prediction_step_s: float = 0.05
    slow_margin_s: float = 1.0
    slow_speed_fraction: float = 0.5
    resume_clear_s: float = 1.0
    # Stop or go at a crossing: going through counts as feasible when the rover's rear clears the
    # agent's lane at least this long before the agent's earliest arrival. It covers the error of
    # the clearing-time model: the speed controller approaches cruise more slowly than the
    # constant comfort acceleration assumed, and the command takes effect a control period late.
    go_margin_s: float = 0.1
    # Moving obstacles that are no longer observed are kept (predicted at constant velocity)
    # this long; so is an obstacle at rest that has not (yet) proven static. A low object that
    # drops out of view close in (seed 003 §2.1.2) must not make the rover drive into it.
    obstacle_memory_s: float = 2.0
    # A track whose velocity was never estimated (seen for a scan or two: an agent crossing the
    # view, a fragment) is kept only this long once it leaves the input: it could be anywhere by
    # now, and remembering it where it was would hold the rover for a ghost. A low object at
    # rest is in view long enough to get a velocity (and to prove static) before it drops out.
    unconfirmed_memory_s: float = 0.5
    # An obstacle known to be at rest is remembered for good (until seen through) only once it
    # has been seen at the same place (within static_place_tolerance_m of where it was first seen
    # there) in static_min_observations inputs spanning static_min_span_s: a cart passing close in
    # front, misreported as static for a scan or two, is not a wall. 3 inputs give two intervals
    # of standing still; over 0.5 s anything faster than 0.1 / 0.5 = 0.2 m/s leaves the tolerance
    # (a walker moves 0.6 m), while a low object ahead is in view for seconds before it drops out
    # close in (the VLP-16 on the top mount, 0.586 m, lowest beam -15 deg, loses a 0.3 m object
    # within (0.586 - 0.3) / tan 15 deg = 1.07 m of the sensor).
    static_min_observations: int = 3
    static_min_span_s: float = 0.5
    static_place_tolerance_m: float = 0.1
    # Below this speed an obstacle counts as at rest.
    at_rest_speed_mps: float = 0.1
    # ... or below this many sigmas of its own velocity uncertainty.
    moving_sigmas: float = 2.0
    # Stop at the end of the path (a goal), as in front of an obstacle but without margin.
    stop_at_path_end: bool = True
    # Obstacles whose bottom is this far above the rover's top are passed under.
    overhead_clearance_m: float = 0.2
    # Occlusion-aware caution (Autoware occlusion_spot style): a phantom agent at the edge of
    # what the rover can see of a hidden approach, moving at phantom_speed_mps; unless the rover
    # clears the conflict before it could arrive, its speed is limited so that it can stop
    # caution_margin_m before the conflict point. With connected policies it applies only while
    # the V2I data is older than v2i_fresh_s (or missing); then the pole camera's view of the lane
    # still counts, shortened by how far a phantom could have come since (phantom speed x age).
    # From standstill the rover goes when it can get through (response, then comfort acceleration
    # to cruise) before a phantom could arrive; once past its caution stop point it is committed.
    phantom_speed_mps: float = 3.0
    phantom_half_width_m: float = 0.15
    # Along its lane (seed 003's RC car is 0.45 m long): it takes its length at its speed to come
    # wholly into view, and only then can its velocity be trusted.
    phantom_half_length_m: float = 0.225
    caution_margin_m: float = 0.3
    # A caution limit below this is a stop: the rover stops and holds there instead of crawling
    # on (near its stop point the limit falls as room / (t_e + t_d + t_r), so following it the
    # rover would approach that point exponentially, never arriving), and drives again once the
    # limit where it stands is twice this (no stop-and-go at the threshold). 0: no floor.
    creep_floor_mps: float = 0.05
    v2i_fresh_s: float = 0.5
    # ``connected``: the link counts as lost once the newest V2I data is older than this (a few
    # message periods and their latency), or nothing has come for this long since the start;
    # from then on the same caution as connected_cautious, until fresh data arrives again.
    v2i_lost_s: float = 1.0
    # Growth of a predicted obstacle's position sigma (m per s of prediction), and how many
    # sigmas are added to the safety distance.
    prediction_sigma_rate_mps: float = 0.2
    prediction_sigmas: float = 1.0
    # Camera tracks within the rover's radius plus this of its estimated position are the rover
    # (its box centre maps beyond it on the ground: the rover is taller than the agents the MLR
    # was fitted on).
    self_detection_margin_m: float = 0.6
    # Above this commanded deceleration the command counts as brake onset in the metrics.
    brake_onset_decel_mps2: float = 0.5

    def validate(self, prefix: str = "controller") -> None:
        for f in dc.fields(self):
            v = getattr(self, f.name)
            if f.name in ("stop_at_path_end",):
                continue
            if f.name in (
                "stop_margin_m",
                "corridor_margin_m",
                "safety_distance_m",
                "slow_margin_s",
                "resume_clear_s",
                "obstacle_memory_s",
                "at_rest_speed_mps",
                "overhead_clearance_m",
                "caution_margin_m",
                "prediction_sigma_rate_mps",
                "prediction_sigmas",
                "phantom_half_width_m",
                "phantom_half_length_m",
                "self_detection_margin_m",
                "go_margin_s",
                "static_min_span_s",
                "unconfirmed_memory_s",
                "creep_floor_mps",
            ):
                ok = v >= 0
            elif f.name == "slow_speed_fraction":
                ok = 0 < v <= 1
            elif f.name == "static_min_observations":
                ok = isinstance(v, int) and not isinstance(v, bool) and v >= 1
            else:
                ok = v > 0
            if not ok:
                raise ScenarioError(f"field '{prefix}.{f.name}': invalid value {v!r}")


@dc.dataclass(frozen=True)
class EgoGeometry:
    half_length_m: float
    half_width_m: float
    wheelbase_m: float
    height_m: float = 0.65

    @property
    def radius(self) -> float:
        return math.hypot(self.half_length_m, self.half_width_m)


@dc.dataclass(frozen=True)
class Crossing:
    """Where a moving obstacle's predicted path crosses the rover's, and what the rover can do
    about it. Distances are the travel of the rover's body along its path from now."""

    stop_room_m: float  # until its footprint comes within safety_distance_m of the agent's lane (<= 0: inside)
    clear_m: float  # until its rear is past the lane's far edge (<= 0: through; inf: beyond reach)
    arrival_s: float  # the agent's earliest arrival within safety_distance_m of the rover's corridor
    clear_s: float  # the rover's time to clear: its response at its speed, then comfort acceleration
    decision: Decision


@dc.dataclass(frozen=True)
class _Sighting:
    """A remembered obstacle: its latest report, and how long it has been seen at one place."""

    obstacle: Obstacle
    anchor: tuple[float, float]  # where it was first seen at its current place
    since_s: float  # the capture time of that first sighting
    count: int  # inputs (distinct capture times) that saw it there


@dc.dataclass(frozen=True)
class _Memory:
    sightings: tuple[_Sighting, ...] = ()

    def __deepcopy__(self, memo):
        return self  # immutable


def _initial_state() -> ControllerState:
    """Cruising, no threat, nothing yet in the way."""
    x0 = ControllerState(np.zeros(len(ControllerState.get_fields())))
    x0.mode, x0.threat_id = Mode.CRUISE, ThreatMarker.NONE
    x0.free_distance_m = x0.min_gap_m = np.inf
    x0.last_demanded_s = -np.inf
    x0.threat_x = x0.threat_y = x0.threat_stamp_s = np.nan
    x0.decision = Decision.NONE
    return x0


class CollisionAwareController(LeafSystem):
    """Inputs: ``ego_state`` [x, y, yaw, vx, vy, yaw_rate] (estimate), ``obstacles`` (ObstacleList);
    for caution, optionally ``visible_length`` and ``channel_visible_length`` (the occlusion
    monitor's: per hidden approach, the lane vouched for, together and per onboard channel of
    ``channel_detection_s``) and ``v2i_stats``.
    Outputs: ``command`` [accel, steer]; ``status`` (``ControllerStatus``).

    ``sensor_positions_B``: per obstacle source ("lidar", ...), where its sensor sits on the rover
    (x, y, z in the body frame, z above the ground); the pole camera's is ``camera_position``
    (world). Sources with a known position clear remembered obstacles they see through."""

    def __init__(
        self,
        config: ControllerConfig,
        path: Path,
        cruise_speed_mps: float,
        ego: EgoGeometry,
        max_decel_mps2: float,
        max_accel_mps2: float,
        stopping_distance,
        caution: str = "off",
        conflict_points=(),
        response_time_s: float = 0.15,
        detection_latency_s: float = 0.0,
        camera_confirmation_s: float = 0.0,
        channel_detection_s=(),
        camera_position=None,
        v2i_coverage_m=(),
        sensor_positions_B=None,
        camera_point_height_frac: float = 0.5,
        name: str = "controller",
    ):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._path = path
        self._cruise = cruise_speed_mps
        self._ego = ego
        self._max_decel = max_decel_mps2
        self._max_accel = max_accel_mps2
        self._stopping_distance = stopping_distance  # v -> distance from brake command to rest
        # caution: "off", "always" (onboard_cautious), "when_v2i_stale" (connected_cautious) or
        # "when_v2i_lost" (connected).
        self._caution = caution
        self._conflict_s = [path.project(p)[0] for p in conflict_points]
        self._response = response_time_s  # dead time + lag + a control period
        # From an agent coming into the onboard sensors' view to its trusted track here, and how
        # long one must be in the pole camera's view before V2I carries it (pipeline_latency.py).
        self._detection = detection_latency_s
        self._camera_confirmation = camera_confirmation_s
        # Per occlusion-monitor channel: that latency from a phantom in its own view (empty: none).
        self._channel_detection = tuple(float(t) for t in channel_detection_s)
        # Per approach: how far along the hidden lane the pole camera sees (its V2I data vouches
        # for that stretch as of the message's capture time).
        self._v2i_coverage = [float(c) for c in v2i_coverage_m]
        # Where the infrastructure camera is (x, y, z), for telling its tracks of the rover itself.
        self._camera = None if camera_position is None else np.asarray(camera_position, float)
        # Where up the rover the camera's ground point is taken (a fraction of its height): 0.5
        # for an image box's centre (lands beyond the rover), 0 for its bottom centre or the
        # oracle's footprint (no height error).
        self._camera_point_frac = float(camera_point_height_frac)
        self._sensors_B = {k: np.asarray(p, float) for k, p in (sensor_positions_B or {}).items()}
        self._ego_state = self.DeclareVectorInputPort("ego_state", 6)
        self._obstacles = self.DeclareAbstractInputPort("obstacles", AbstractValue.Make(ObstacleList()))
        # Optional: visible length of each hidden approach, and the V2I link's stats.
        self._visible = self.DeclareVectorInputPort("visible_length", max(1, len(conflict_points)))
        n_channel = max(1, len(conflict_points) * len(self._channel_detection))
        self._channel_visible = self.DeclareVectorInputPort("channel_visible_length", n_channel)
        self._v2i = self.DeclareVectorInputPort("v2i_stats", len(V2iStats.get_fields()))
        self._xd = self.DeclareDiscreteState(_initial_state()[:])
        # Obstacles remembered from earlier inputs, by (source, id), with their sighting record.
        self._memory = self.DeclareAbstractState(AbstractValue.Make(_Memory()))
        # The recalled obstacles, computed once per control period: the discrete update (the
        # decision) and the unrestricted one (the memory) both read them from the same context.
        self._recalled = self.DeclareCacheEntry(
            "obstacles recalled and the memory to keep",
            ValueProducer(
                allocate=lambda: AbstractValue.Make(([], _Memory())),
                calc=lambda context, value: value.set_value(self._recall(context)),
            ),
        )
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._remember)
        # Forced versions, for unit tests and stepping by hand.
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._remember)
        self.DeclareVectorOutputPort("command", 2, self._calc_command, prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "status", len(ControllerStatus.get_fields()), self._calc_status, prerequisites_of_calc={self.xd_ticket()}
        )

    # -- risk ------------------------------------------------------------------------------------

    def stopping_need(self, v):
        """Free distance the rover needs ahead at speed ``v`` (scalar or array) to stop short of an
        obstacle with ``stop_margin_m`` to spare: the stopping distance from a brake command, plus
        the travel of one control period before the command is issued, plus the margin. What the
        controller brakes on, and what the metrics call "braking became necessary"."""
        cfg = self._config
        return self._stopping_distance(v) + v / cfg.rate_hz + cfg.stop_margin_m

    def _at_rest(self, ob) -> bool:
        # A track whose speed is within its own uncertainty is not known to move: a cluster
        # centroid that wanders over a parked object must not look like a crossing agent.
        speed = math.hypot(*ob.v_W)
        return (
            ob.static
            or speed < self._config.at_rest_speed_mps
            or speed < self._config.moving_sigmas * ob.velocity_sigma
        )

    def _known_at_rest(self, ob) -> bool:
        # Static, or a track whose velocity is known and small: what the rover may wait for for good.
        return ob.static or (ob.velocity_known and math.hypot(*ob.v_W) < self._config.at_rest_speed_mps)

    def free_distance(self, s_body: float, obstacles) -> tuple[float, int]:
        """How far the rover can drive along its path before its footprint, widened by
        ``corridor_margin_m`` on each side, meets an obstacle at rest; and that obstacle's id."""
        still = [ob for ob in obstacles if self._at_rest(ob)]
        if not still:
            return math.inf, -1
        reach = self._stopping_distance(self._cruise) + self._config.stop_margin_m + 5.0
        ds = np.arange(0.0, reach, 0.02)
        centres = self._path.points_at(s_body + ds)
        headings = self._path.headings_at(s_body + ds)
        ego_half = (self._ego.half_length_m, self._ego.half_width_m + self._config.corridor_margin_m)
        c_b = np.array([ob.p_W for ob in still])
        half_b = np.array([ob.half_extents for ob in still])
        yaw_b = np.array([ob.yaw for ob in still])
        # Only obstacles within reach of the swept corridor need the exact test.
        near = np.min(np.linalg.norm(centres[::10, None, :] - c_b[None], axis=2), axis=0) <= (
            np.hypot(*ego_half) + np.hypot(half_b[:, 0], half_b[:, 1]) + 0.2 + 10 * 0.02
        )
        if not np.any(near):
            return math.inf, -1
        idx = np.flatnonzero(near)
        hit = _rectangles_overlap(centres, headings, ego_half, c_b[idx], yaw_b[idx], half_b[idx])
        if not np.any(hit):
            return math.inf, -1
        first = np.where(hit.any(axis=0), hit.argmax(axis=0), len(ds))
        j = int(np.argmin(first))
        return float(ds[first[j]]), still[idx[j]].id

    def moving_risk(self, t_now: float, s_body: float, speed: float, obstacles):
        """Predicted conflicts with moving obstacles, earliest first: ([(time from now, obstacle)],
        min gap over all of them)."""
        cfg = self._config
        ts = np.arange(0.0, cfg.horizon_s + 1e-9, cfg.prediction_step_s)
        ego = self._path.points_at(s_body + speed * ts)
        conflicts, min_gap = [], math.inf
        for ob in obstacles:
            if self._at_rest(ob):
                continue
            ages = ts + (t_now - ob.stamp)
            centres = np.asarray(ob.p_W) + np.outer(ages, ob.v_W)
            # Prediction uncertainty grows with the age of the information.
            sigma = ob.position_sigma + cfg.prediction_sigma_rate_mps * np.maximum(ages, 0.0)
            gap = np.linalg.norm(ego - centres, axis=1) - self._ego.radius - ob.radius - cfg.prediction_sigmas * sigma
            min_gap = min(min_gap, float(gap.min()))
            hit = gap < cfg.safety_distance_m
            if np.any(hit):
                conflicts.append((float(ts[np.argmax(hit)]), ob))
        return sorted(conflicts, key=lambda c: c[0]), min_gap

    def caution_speed(self, context, s_body: float, speed: float) -> float:
        """Speed limit from the hidden approaches (inf when none applies)."""
        cfg = self._config
        if self._caution == "off" or not self._conflict_s:
            return math.inf
        v2i_age = math.inf
        if self._caution in ("when_v2i_stale", "when_v2i_lost") and self._v2i.HasValue(context):
            v2i_age = float(V2iStats(self._v2i.Eval(context)).data_age_s)
            if not v2i_distrusted(self._caution, v2i_age, context.get_time(), cfg):
                return math.inf
        visible = self._visible.Eval(context) if self._visible.HasValue(context) else np.zeros(len(self._conflict_s))
        channels = self._channel_detection if self._channel_visible.HasValue(context) else ()
        per_channel = (
            self._channel_visible.Eval(context).reshape(len(self._conflict_s), len(channels)) if channels else None
        )
        limit = math.inf
        s_front = s_body + self._ego.half_length_m
        rover, phantom = self.rover_limits, self.phantom
        for k, (s_c, onboard) in enumerate(zip(self._conflict_s, visible)):
            camera = self._v2i_coverage[k] if k < len(self._v2i_coverage) else None
            seen = lane_vouched_m(onboard, camera, v2i_age, self._camera_confirmation, phantom)
            t_d = detection_delay_s(onboard, per_channel[k] if channels else (), channels, phantom, rover.detection_s)
            limit = min(
                limit, caution_limit(s_c - s_front, seen, speed, rover, phantom, cfg.caution_margin_m, t_d).speed_mps
            )
        return limit

    @property
    def channel_detection_s(self) -> tuple[float, ...]:
        """Per onboard channel: its detection latency the caution counts (pipeline_latency.py)."""
        return self._channel_detection

    @property
    def rover_limits(self) -> RoverLimits:
        """The rover as the caution computation sees it (control/caution.py)."""
        return RoverLimits(
            self._response,
            self._max_decel,
            min(self._config.comfort_accel_mps2, self._max_accel),
            self._cruise,
            self._ego.half_length_m,
            self._ego.half_width_m,
            self._detection,
        )

    @property
    def camera_confirmation_s(self) -> float:
        """How long an agent must be in the pole camera's view before V2I carries it."""
        return self._camera_confirmation

    @property
    def conflict_s(self) -> list[float]:
        """Arc length along the rover's path of each hidden approach's conflict point."""
        return list(self._conflict_s)

    @property
    def v2i_coverage_m(self) -> list[float]:
        """Per hidden approach: how far along its lane the pole camera sees (empty: no camera)."""
        return list(self._v2i_coverage)

    @property
    def config(self) -> ControllerConfig:
        return self._config

    @property
    def phantom(self) -> Phantom:
        cfg = self._config
        return Phantom(cfg.phantom_speed_mps, cfg.phantom_half_width_m, cfg.phantom_half_length_m)

    def _time_to_drive(self, d: float, v0: float) -> float:
        return time_to_drive(d, v0, self.rover_limits)

    # -- stop or go ------------------------------------------------------------------------------

    def crossing(self, t_now: float, s_body: float, speed: float, ob) -> Crossing | None:
        """Stop or go for a moving obstacle whose predicted path (a lane as wide as its footprint
        across its motion) crosses the rover's path ahead of it; None if it does not cross."""
        cfg = self._config
        v_a = np.asarray(ob.v_W, float)
        if not np.any(v_a):
            return None
        u = v_a / np.linalg.norm(v_a)
        n = np.array([-u[1], u[0]])
        c0 = ob.predicted_center(t_now)
        l_a, w_a = _extents_along(ob, u), _extents_along(ob, n)  # half length / half width of its lane
        back = (self._ego.radius + ob.radius + cfg.safety_distance_m) / _MIN_CROSSING_SIN + _ZONE_STEP_M
        reach = max(speed, self._cruise) * cfg.horizon_s + back
        ds = np.arange(-back, reach, _ZONE_STEP_M)
        p = self._path.points_at(s_body + ds)
        h = self._path.headings_at(s_body + ds)
        lateral, along = (p - c0) @ n, (p - c0) @ u
        sin_cross = np.abs(np.cos(h) * n[0] + np.sin(h) * n[1])  # |heading . n|
        # The rover's half extent across the agent's lane.
        r_n = self._ego.half_length_m * sin_cross + self._ego.half_width_m * np.sqrt(
            np.maximum(1.0 - sin_cross**2, 0.0)
        )
        k = np.flatnonzero(
            (lateral[:-1] * lateral[1:] <= 0.0) & (sin_cross[:-1] >= _MIN_CROSSING_SIN) & (along[:-1] >= -l_a)
        )
        if len(k) == 0:
            return None
        k0 = int(k[0])
        gap = np.abs(lateral) - r_n - w_a  # rover footprint to the lane, across it
        stop_room = _zone_edge(ds, gap - cfg.safety_distance_m, k0, -1)
        clear = _zone_edge(ds, gap, k0, +1)
        heading = float(h[k0])
        arrival = self._arrival_time(t_now, ob, c0, p[k0], heading)
        clear_s = self._time_to_drive(clear, speed) if clear > 0.0 else 0.0
        return Crossing(stop_room, clear, arrival, clear_s, self._decide(speed, stop_room, clear, clear_s, arrival))

    def _arrival_time(self, t_now: float, ob, c0, p_cross, heading: float) -> float:
        """When the obstacle's footprint can first come within safety_distance_m of the rover's
        corridor at the crossing: its predicted distance less prediction_sigmas times its
        position sigma (growing with the age of the information, as in ``moving_risk``)."""
        cfg = self._config
        m = np.array([-math.sin(heading), math.cos(heading)])  # across the rover's path
        offset, closing = float((c0 - p_cross) @ m), float(np.asarray(ob.v_W) @ m)
        if offset * closing > 0.0:
            closing = 0.0  # moving away from the path
        k = cfg.prediction_sigmas
        sigma0 = ob.position_sigma + cfg.prediction_sigma_rate_mps * max(t_now - ob.stamp, 0.0)
        room = abs(offset) - self._ego.half_width_m - cfg.safety_distance_m - _extents_along(ob, m) - k * sigma0
        return float(max(room, 0.0) / max(abs(closing) + k * cfg.prediction_sigma_rate_mps, 1e-9))

    def _decide(self, speed: float, stop_room: float, clear: float, clear_s: float, arrival: float) -> Decision:
        """Stop short if it can (with stopping_need's margin), else go through if it clears
        go_margin_s ahead of the agent's arrival, else neither."""
        if clear <= 0.0:
            return Decision.GO_THROUGH  # its rear is past the lane: braking cannot help
        standing_outside = speed < _STANDSTILL_MPS and stop_room >= 0.0
        if self.stopping_need(speed) <= stop_room or standing_outside:
            return Decision.STOP_SHORT  # holds whatever the agent does next: preferred
        if clear_s + self._config.go_margin_s <= arrival:
            return Decision.GO_THROUGH
        return Decision.NEITHER

    def _goes_through(self, t: float, s_body: float, v: float, obstacles, threat: int) -> bool:
        """Is ``threat`` a moving obstacle whose lane the rover can no longer stop short of but
        clears ahead of it? (Then a stop held for it must be let go.)"""
        ob = next((o for o in obstacles if o.id == threat and not self._at_rest(o)), None)
        c = self.crossing(t, s_body, v, ob) if ob is not None else None
        return c is not None and c.decision == Decision.GO_THROUGH

    def _risk_mode(self, t: float, s_body: float, v: float, conflicts) -> tuple[Mode, int, Decision]:
        """The mode the moving risks ask for, the threat that sets it and its stop-or-go decision."""
        cfg = self._config
        t_stop = self._stopping_distance(v) / max(v, 0.1)
        mode, threat, decision, going = Mode.CRUISE, ThreatMarker.NONE, Decision.NONE, None
        for t_c, ob in conflicts:
            c = self.crossing(t, s_body, v, ob)
            d = Decision.NONE if c is None else c.decision
            if d == Decision.GO_THROUGH:
                going = going if going is not None else ob.id
                continue
            near = t_c <= t_stop + cfg.slow_margin_s
            if d == Decision.STOP_SHORT:
                # Stop while stopping short is still feasible one control period from now.
                near = near or c.stop_room_m - v / cfg.rate_hz < self.stopping_need(v)
            m = Mode.STOP if near or d == Decision.NEITHER else Mode.SLOW
            if m > mode or (m == mode and d > decision):
                mode, threat, decision = m, ob.id, d
        if going is not None:
            if mode == Mode.STOP:
                return Mode.STOP, threat, Decision.NEITHER  # a stop here stands in the lane it could clear
            return Mode.CRUISE, going, Decision.GO_THROUGH  # slowing would eat the clearing margin
        return mode, threat, decision

    # -- memory ----------------------------------------------------------------------------------

    def _current_obstacles(self, context) -> list:
        """The input less what is not in the rover's way: obstacles whose bottom is above the
        rover (a ceiling, a lintel, a sign) and the pole camera's tracks of the rover itself."""
        clear = self._ego.height_m + self._config.overhead_clearance_m
        t = context.get_time()
        px, py, _, vx, vy, _ = self._ego_state.Eval(context)
        return [
            o
            for o in self._obstacles.Eval(context)
            if o.z_range[0] <= clear and not self._is_self(o, px, py, vx, vy, t)
        ]

    def _recall(self, context) -> tuple[list, _Memory]:
        """The current input plus the remembered obstacles it no longer contains and that are
        not forgotten; and the memory to keep."""
        current = self._current_obstacles(context)
        memory: _Memory = context.get_abstract_state(self._memory).get_value()
        old = {(s.obstacle.source, s.obstacle.id): s for s in memory.sightings}
        sightings = [self._sighted(old.get((o.source, o.id)), o) for o in current]
        keys = {(o.source, o.id) for o in current}
        by_source = {}
        for o in current:
            by_source.setdefault(o.source, []).append(o)
        # As arrays once per source: every remembered obstacle is checked against them.
        returns = {source: _Returns.of(found) for source, found in by_source.items()}
        absent = [s for s in memory.sightings if (s.obstacle.source, s.obstacle.id) not in keys]
        seen_through = self._seen_through(context, absent, returns)
        obstacles = list(current)
        for s, through in zip(absent, seen_through):
            if through or self._timed_out(context, s):
                continue
            obstacles.append(s.obstacle)
            sightings.append(s)
        return obstacles, _Memory(tuple(sightings))

    def _sighted(self, before: _Sighting | None, o) -> _Sighting:
        if before is not None and o.stamp == before.obstacle.stamp:
            return _Sighting(o, before.anchor, before.since_s, before.count)  # the same input again
        if before is not None and math.dist(o.p_W, before.anchor) <= self._config.static_place_tolerance_m:
            return _Sighting(o, before.anchor, before.since_s, before.count + 1)
        return _Sighting(o, (float(o.p_W[0]), float(o.p_W[1])), o.stamp, 1)

    def _proven_static(self, s: _Sighting) -> bool:
        """Known to be at rest and seen at one place often and long enough to be remembered for good."""
        cfg = self._config
        return (
            self._known_at_rest(s.obstacle)
            and s.count >= cfg.static_min_observations
            and s.obstacle.stamp - s.since_s >= cfg.static_min_span_s - 1e-9
        )

    def _seen_through(self, context, sightings: list[_Sighting], returns: dict) -> list[bool]:
        """Per remembered obstacle: is it at rest and does its sensor now see through it (a sight
        line of a later capture of the same source passes through its footprint)? Tested per
        source for all its remembered obstacles at once (each control period there are a few to
        dozens, most from different captures; every test is from the source's latest capture's
        place, the one a later capture's returns are seen from)."""
        through = [False] * len(sightings)
        by_source: dict[str, list[int]] = {}
        for i, s in enumerate(sightings):
            o = s.obstacle
            if o.source in returns and self._at_rest(o):
                by_source.setdefault(o.source, []).append(i)
        for source, members in by_source.items():
            origin = self._sensor_origin(context, source, returns[source].latest_stamp)
            if origin is None:
                continue
            hit = _sight_lines_through_each(origin, returns[source], [sightings[i].obstacle for i in members])
            for i, h in zip(members, hit.tolist()):
                through[i] = h
        return through

    def _timed_out(self, context, s: _Sighting) -> bool:
        """Not proven static and older than its memory time."""
        o, cfg = s.obstacle, self._config
        memory = cfg.obstacle_memory_s if (o.static or o.velocity_known) else cfg.unconfirmed_memory_s
        return not self._proven_static(s) and context.get_time() - o.stamp > memory

    def _sensor_origin(self, context, source: str, stamp: float | None) -> np.ndarray | None:
        """Where the sensor of ``source`` was (x, y, z) when it captured returns stamped
        ``stamp`` (None: there are none): the pole camera's position, or the mount on the rover,
        placed by the estimate run back at its velocity to the capture time."""
        if source == "camera" and self._camera is not None:
            return self._camera
        p_B = self._sensors_B.get(source)
        if p_B is None or stamp is None:
            return None
        x, y, yaw, vx, vy, _ = self._ego_state.Eval(context)
        dt = context.get_time() - stamp
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x - vx * dt + c * p_B[0] - s * p_B[1], y - vy * dt + s * p_B[0] + c * p_B[1], p_B[2]])

    def _is_self(self, ob, px: float, py: float, vx: float, vy: float, t: float) -> bool:
        """The pole camera sees the rover too: a camera track where the rover is is the rover
        itself (self-detection), not an obstacle; so is one a little further out that moves with
        it (the rover's image blob can split in two near the camera)."""
        if ob.source != "camera":
            return False
        p = ob.predicted_center(t)
        d = math.hypot(p[0] - px, p[1] - py)
        if self._camera is not None:
            # The camera maps the rover's image point to the ground where its ray through that
            # height of the rover lands: for the box centre (mid-height) beyond the rover, away
            # from the camera, by a factor H / (H - h/2) of the horizontal distance (0.8 m at
            # 8 m); for the bottom centre at its foot. Measure to that segment.
            c, H = self._camera[:2], self._camera[2]
            h = min(self._ego.height_m * self._camera_point_frac, 0.9 * H)
            q0 = np.array([px, py])
            q1 = c + (q0 - c) * H / (H - h)
            seg = q1 - q0
            u = float(np.clip(np.dot(p - q0, seg) / max(float(np.dot(seg, seg)), 1e-9), 0.0, 1.0))
            d = min(d, float(np.linalg.norm(p - (q0 + u * seg))))
        margin = self._config.self_detection_margin_m
        if d < self._ego.radius + margin:
            return True
        return d < self._ego.radius + 2 * margin and math.hypot(ob.v_W[0] - vx, ob.v_W[1] - vy) < 0.6

    def _remember(self, context, state):
        state.get_mutable_abstract_state(self._memory).set_value(self._recalled.Eval(context)[1])

    def _update(self, context, discrete_state):
        cfg = self._config
        x = ControllerState(context.get_discrete_state(self._xd).get_value().copy())
        mode_prev, last_high = int(x.mode), x.last_demanded_s
        px, py, yaw, vx, vy, _ = self._ego_state.Eval(context)
        obstacles = self._recalled.Eval(context)[0]
        t = context.get_time()
        speed = math.cos(yaw) * vx + math.sin(yaw) * vy
        s_body, _ = self._path.project((px, py))

        free, static_id = self.free_distance(s_body, obstacles)
        if cfg.stop_at_path_end:
            to_goal = self._path.length - (s_body + self._ego.half_length_m) + cfg.stop_margin_m
            if to_goal < free:
                free, static_id = to_goal, ThreatMarker.GOAL
        v = max(speed, 0.0)
        conflicts, min_gap = self.moving_risk(t, s_body, v, obstacles)

        mode, threat = Mode.CRUISE, ThreatMarker.NONE
        if free <= self.stopping_need(v):
            mode, threat = Mode.STOP, static_id
        risk_mode, risk_threat, decision = self._risk_mode(t, s_body, v, conflicts)
        if risk_mode > mode or (decision == Decision.GO_THROUGH and mode == Mode.CRUISE):
            mode, threat = risk_mode, risk_threat
        if (
            mode < mode_prev
            and decision != Decision.GO_THROUGH
            and self._goes_through(t, s_body, v, obstacles, int(x.threat_id))
        ):
            decision, threat = Decision.GO_THROUGH, int(x.threat_id)
        going = decision == Decision.GO_THROUGH and mode < Mode.STOP
        # Hysteresis: relax to a lower mode only after resume_clear_s without the higher one;
        # not when going through (a held stop would stand in the agent's lane).
        if mode >= mode_prev or going:
            last_high = t
        elif t - last_high < cfg.resume_clear_s:
            mode, threat = mode_prev, int(x.threat_id)
        else:
            last_high = t

        accel, mode, threat, creep_hold = self._command(context, s_body, speed, mode, threat, going, x.creep_hold > 0.5)
        steer = pure_pursuit_steer(px, py, yaw, self._path, cfg.lookahead_m, self._ego.wheelbase_m)
        ob = next((o for o in obstacles if o.id == threat), None)
        at_rest = threat == ThreatMarker.GOAL or (ob is not None and self._at_rest(ob))
        # Will it stay (a lasting stop for it may end a run), not merely a track at rest within
        # its uncertainty (a car that will move on)?
        stays = threat == ThreatMarker.GOAL or (ob is not None and self._known_at_rest(ob))
        where = ob.predicted_center(t) if ob is not None else (x.threat_x, x.threat_y)
        # When the threat obstacle was captured (kept while the mode holds for it): where it was
        # seen then, for telling a stale observation of a real body from a ghost.
        stamp = ob.stamp if ob is not None else (x.threat_stamp_s if int(threat) == int(x.threat_id) else np.nan)
        x.accel, x.steer, x.mode, x.threat_id = accel, steer, int(mode), int(threat)
        x.free_distance_m, x.min_gap_m, x.last_demanded_s = free, min_gap, last_high
        x.threat_at_rest, x.threat_x, x.threat_y, x.threat_stays = float(at_rest), where[0], where[1], float(stays)
        x.decision, x.threat_stamp_s, x.creep_hold = int(decision), stamp, float(creep_hold)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x[:])

    def _command(
        self, context, s_body: float, speed: float, mode: Mode, threat: int, going: bool, creep_hold: bool
    ) -> tuple[float, Mode, int, bool]:
        """The acceleration for the mode (full braking to stop, the comfort acceleration towards
        the mode's speed, and the caution limit), the mode and threat caution may raise, and
        whether the rover holds below the caution's creep floor."""
        cfg = self._config
        v_caution = self.caution_speed(context, s_body, max(speed, 0.0))
        if mode == Mode.STOP:
            return -self._max_decel, mode, threat, False
        target = self._cruise * (cfg.slow_speed_fraction if mode == Mode.SLOW else 1.0)
        # The speed loop lags its target by 1 / speed_gain_per_s: follow the limit where the rover
        # will be by then, so that it slows along the limit instead of overrunning it and braking.
        v_ahead = min(v_caution, self.caution_speed(context, s_body + max(speed, 0.0) / cfg.speed_gain_per_s, speed))
        # Below the floor the limit is a stop, held until the limit where it stands is twice it.
        creep_hold = v_ahead < cfg.creep_floor_mps * (2.0 if creep_hold else 1.0)
        if v_ahead < target:
            target = 0.0 if creep_hold else v_ahead
            mode = max(mode, Mode.SLOW)
            threat = threat if threat >= 0 and not going else ThreatMarker.CAUTION
        accel = cfg.speed_gain_per_s * (target - speed)
        accel = min(max(accel, -cfg.comfort_accel_mps2), min(cfg.comfort_accel_mps2, self._max_accel))
        if speed > v_caution + 0.02:
            # The caution limit is the fastest speed from which the rover can still stop
            # short of the hidden lane: above it, only full braking keeps that true.
            return -self._max_decel, mode, threat, creep_hold
        if going:
            accel = max(accel, 0.0)  # through the lane at its speed or faster: no braking
        return accel, mode, threat, creep_hold

    def _calc_command(self, context, output):
        x = ControllerState(context.get_discrete_state(self._xd).get_value())
        output.SetFromVector([x.accel, x.steer])

    def _calc_status(self, context, output):
        x = ControllerState(context.get_discrete_state(self._xd).get_value())
        status = ControllerStatus(np.zeros(len(ControllerStatus.get_fields())))
        status.mode, status.threat_id = x.mode, x.threat_id
        status.free_distance_m, status.min_predicted_gap_m = min(x.free_distance_m, 1e3), min(x.min_gap_m, 1e3)
        status.threat_at_rest, status.threat_x, status.threat_y = x.threat_at_rest, x.threat_x, x.threat_y
        status.threat_stays, status.decision, status.threat_stamp_s = x.threat_stays, x.decision, x.threat_stamp_s
        output.SetFromVector(status[:])


def v2i_distrusted(caution: str, data_age_s, t, cfg: ControllerConfig):
    """Whether caution takes over from the V2I data (scalars or arrays of samples):
    connected_cautious ("when_v2i_stale") once the data is older than v2i_fresh_s; connected
    ("when_v2i_lost") once the link has been silent for v2i_lost_s -- each counted from the
    newest data's capture, or, before any data, from the start of the run (the link has that
    long to deliver its first)."""
    age = np.minimum(data_age_s, t)
    if caution == "when_v2i_stale":
        return age > cfg.v2i_fresh_s
    return age > cfg.v2i_lost_s


def _extents_along(ob, axis) -> float:
    """Half extent of an obstacle's footprint rectangle along a unit axis (x, y)."""
    c, s = math.cos(ob.yaw), math.sin(ob.yaw)
    hx, hy = ob.half_extents
    return hx * abs(c * axis[0] + s * axis[1]) + hy * abs(-s * axis[0] + c * axis[1])


def _zone_edge(ds: np.ndarray, g: np.ndarray, k0: int, step: int) -> float:
    """Where ``g`` (negative inside a zone that contains samples k0 and k0 + 1) first turns
    non-negative going from the zone in direction ``step`` (-1: back, +1: ahead), linearly
    interpolated between samples; the first (-1) or infinity (+1) when it stays inside."""
    inside = g < 0.0
    if step < 0:
        out = np.flatnonzero(~inside[: k0 + 1])
        if len(out) == 0:
            return float(ds[0])
        j = int(out[-1])  # outside at j, inside at j + 1
        a, b = j, j + 1
    else:
        out = np.flatnonzero(~inside[k0 + 1 :])
        if len(out) == 0:
            return math.inf
        b = k0 + 1 + int(out[0])  # inside at b - 1, outside at b
        a = b - 1
    if g[a] == g[b]:
        return float(ds[b])
    return float(ds[a] + (ds[b] - ds[a]) * (0.0 - g[a]) / (g[b] - g[a]))


@dc.dataclass(frozen=True)
class _Returns:
    """One source's current obstacles as arrays, for the see-through test: every one's stamp,
    and the centres, radii and height spans of those of known height (an infinite top proves
    nothing)."""

    stamp: np.ndarray  # (N,) every return's
    known: np.ndarray  # (N,) bool: of finite height
    p: np.ndarray  # (K, 2) the known ones'
    radius: np.ndarray  # (K,)
    z: np.ndarray  # (K, 2)

    @staticmethod
    def of(returns) -> "_Returns":
        known = np.array([math.isfinite(q.z_range[1]) for q in returns], bool)
        qs = [q for q, k in zip(returns, known, strict=True) if k]
        return _Returns(
            np.array([q.stamp for q in returns], float),
            known,
            np.array([q.p_W[:2] for q in qs], float).reshape(-1, 2),
            np.array([q.radius for q in qs], float),
            np.array([q.z_range for q in qs], float).reshape(-1, 2),
        )

    @property
    def latest_stamp(self) -> float | None:
        return float(self.stamp.max()) if len(self.stamp) else None


def _sight_lines_through_each(origin, returns: _Returns, obstacles) -> np.ndarray:
    """Per obstacle r of ``obstacles``: does a measured sight line from the sensor at ``origin``
    (x, y, z) to any of the ``returns`` (a source's obstacles as ``_Returns``) captured after r
    pass through r's footprint, within its height span, before reaching that return? The rays
    to a return end at its centre and at heights over its z range; returns or obstacles of
    unknown height (an infinite top) prove nothing, nor does a return of r's own capture (that
    scan saw both). Vectorised over the obstacles and the returns: (M, N) sight lines, each
    computed with the same operations in the same order as one at a time."""
    out = np.zeros(len(obstacles), bool)
    m = [i for i, r in enumerate(obstacles) if math.isfinite(r.z_range[1])]
    if not m or not len(returns.radius):
        return out
    rs = [obstacles[i] for i in m]
    p_q, rad, zq = returns.p, returns.radius, returns.z
    o = np.asarray(origin[:2], float)
    d = p_q - o
    length = np.hypot(d[:, 0], d[:, 1])
    # The segment o + lam d in each r's frame, clipped to its rectangle (slabs), up to q's near side.
    cs = [(math.cos(r.yaw), math.sin(r.yaw)) for r in rs]
    rot = np.array([[[c, s], [-s, c]] for c, s in cs]).reshape(-1, 2, 2)  # (M, 2, 2)
    p_r = np.array([r.p_W[:2] for r in rs], float).reshape(-1, 2)
    half = np.array([r.half_extents for r in rs], float).reshape(-1, 2)
    a0 = np.matmul(rot, (o - p_r)[:, :, None])[:, :, 0]  # (M, 2): rot @ (o - p_r), per r
    a1 = np.matmul(d[None], rot.transpose(0, 2, 1))  # (M, N, 2): d @ rot.T, per r
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.zeros(a1.shape[:2])
        hi = np.broadcast_to(1.0 - rad / np.maximum(length, 1e-12), lo.shape)
        later = returns.stamp[returns.known][None, :] > np.array([r.stamp for r in rs], float)[:, None]
        ok = later & (length > rad + 1e-9)
        for k in range(2):
            h, a0k, a1k = half[:, k : k + 1], a0[:, k : k + 1], a1[:, :, k]
            flat = np.abs(a1k) < 1e-12
            ok = ok & ~(flat & (np.abs(a0k) > h))
            t0, t1 = (-h - a0k) / a1k, (h - a0k) / a1k
            lo = np.where(flat, lo, np.maximum(lo, np.minimum(t0, t1)))
            hi = np.where(flat, hi, np.minimum(hi, np.maximum(t0, t1)))
        ok = ok & ((hi - lo) * length >= _MIN_SEE_THROUGH_M)
        if not ok.any():
            return out
        zr = np.array([r.z_range for r in rs], float)  # (M, 2)
        meets = _heights_meet(float(origin[2]), zq, zr, lo, hi)
    out[m] = (ok & meets).any(axis=1)
    return out


def _heights_meet(z0: float, zq, zr, lo, hi) -> np.ndarray:
    """Per sight line (r, q): is there a lam in [lo, hi] and a ray height between
    z0 + (zq[q, 0] - z0) lam and z0 + (zq[q, 1] - z0) lam that lies within [zr[r, 0], zr[r, 1]]?
    (Both bounds are linear in lam, so checking the interval's ends and the lams where a bound
    meets zr's ends suffices.) ``zq`` (N, 2), ``zr`` (M, 2), ``lo``/``hi`` (M, N): (M, N)."""
    slope = zq - z0  # (N, 2)
    zr0, zr1 = zr[:, :1], zr[:, 1:]  # (M, 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        meet = [(zr_k - z0) / slope[:, b] for b in range(2) for zr_k in (zr0, zr1)]
    cands = np.stack(
        [lo, hi] + [np.where(np.abs(slope[:, b]) > 1e-12, m, lo) for b, m in zip((0, 0, 1, 1), meet)], axis=-1
    )  # (M, N, 6)
    valid = (cands >= lo[..., None] - 1e-12) & (cands <= hi[..., None] + 1e-12)
    z_a = z0 + slope[:, None, 0] * cands
    z_b = z0 + slope[:, None, 1] * cands
    low, high = np.minimum(z_a, z_b), np.maximum(z_a, z_b)
    return (valid & (low <= zr1[..., None] + 1e-9) & (high >= zr0[..., None] - 1e-9)).any(axis=-1)


def _rectangles_overlap(centres, headings, half, c_b, yaw_b, half_b) -> np.ndarray:
    """Separating-axis test of rectangles A (centres (N, 2), headings (N,), common half extents)
    against rectangles B (centres (M, 2), yaws (M,), half extents (M, 2)): (N, M), True where
    they overlap. On each of the four axes (A's and B's length and width directions) the
    centres' distance is compared with the sum of the projected half extents; the dot products
    are written out (each as p0 q0 + p1 q1) instead of stacked (N, M, 2) arrays."""
    ca, sa = np.cos(headings)[:, None], np.sin(headings)[:, None]  # A's length axis (N, 1)
    cb, sb = np.cos(yaw_b)[None, :], np.sin(yaw_b)[None, :]  # B's (1, M)
    dx, dy = c_b[None, :, 0] - centres[:, None, 0], c_b[None, :, 1] - centres[:, None, 1]
    h0, h1 = half
    hb0, hb1 = half_b[None, :, 0], half_b[None, :, 1]
    # The dot products of A's axes (u, v) and B's (u, v) with each axis, then the test. The
    # terms that are 1 or 0 on paper (u . u, u . v) stay computed: the stacked form's bits.
    axes = (
        # (A.u, A.v, B.u, B.v, d) . A.u
        (ca * ca + sa * sa, -sa * ca + ca * sa, cb * ca + sb * sa, -sb * ca + cb * sa, dx * ca + dy * sa),
        # . A.v
        (ca * -sa + sa * ca, -sa * -sa + ca * ca, cb * -sa + sb * ca, -sb * -sa + cb * ca, dx * -sa + dy * ca),
        # . B.u
        (ca * cb + sa * sb, -sa * cb + ca * sb, cb * cb + sb * sb, -sb * cb + cb * sb, dx * cb + dy * sb),
        # . B.v
        (ca * -sb + sa * cb, -sa * -sb + ca * cb, cb * -sb + sb * cb, -sb * -sb + cb * cb, dx * -sb + dy * cb),
    )
    overlap = np.ones(dx.shape, dtype=bool)
    for ua, va, ub, vb, d in axes:
        overlap &= np.abs(d) <= (h0 * np.abs(ua) + h1 * np.abs(va)) + (hb0 * np.abs(ub) + hb1 * np.abs(vb))
    return overlap
