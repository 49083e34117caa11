"""The rover's collision-aware controller: path following, cruise speed, braking on obstacles.

* Path following: pure pursuit on the rover's path.
* Obstacles at rest (static, or slower than ``at_rest_speed_mps``): the free distance along the path to the first obstacle footprint that the
  rover's corridor meets; when it shrinks to the stopping distance plus ``stop_margin_m`` the
  rover brakes at full deceleration and halts about ``stop_margin_m`` in front of it.
* Moving obstacles: the rover (along its path at its current speed) and each obstacle
  (constant velocity from its capture time) are predicted over ``horizon_s``; a risk exists when
  the predicted centres come closer than both footprint radii plus ``safety_distance_m`` (seed 003
  eq. 2, Euclidean distance of predicted positions). A risk whose conflict is further away than
  the time needed to stop plus ``slow_margin_s`` slows the rover; a nearer one stops it.
* Hysteresis: the mode only relaxes after ``resume_clear_s`` without the risk that set it.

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
from pydrake.systems.framework import LeafSystem

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.path import Path, pure_pursuit_steer
from lbdrake.messages import ObstacleList
from lbdrake.errors import ScenarioError



class Mode(enum.IntEnum):
    """What the controller does; ordered: a higher mode is more restrictive."""
    CRUISE = 0
    SLOW = 1
    STOP = 2


class ThreatMarker(enum.IntEnum):
    """Threat ids that are not obstacles (obstacle ids are >= 0)."""
    NONE = -1
    GOAL = -2           # the end of the path
    CAUTION = -3        # a phantom agent behind an occlusion


# The ``status`` output: mode, threat id, free distance along the path (m), minimum predicted gap
# (m), threat treated as at rest (0/1: also when only within its velocity uncertainty), where the
# threat is (x, y), threat known to stand still (0/1: what the rover may wait for for good).
ControllerStatus = namedview("ControllerStatus", [
    "mode", "threat_id", "free_distance_m", "min_predicted_gap_m", "threat_at_rest", "threat_x", "threat_y",
    "threat_stays"])
# The discrete state: the command, the status fields and when the current mode was last demanded.
ControllerState = namedview("ControllerState", [
    "accel", "steer", "mode", "threat_id", "free_distance_m", "min_gap_m", "last_demanded_s", "threat_at_rest",
    "threat_x", "threat_y", "threat_stays"])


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
    # Moving obstacles that are no longer observed are kept (predicted at constant velocity)
    # this long; obstacles known to be at rest are kept until observed again. A low object that
    # drops out of view close in (seed 003 §2.1.2) must not make the rover drive into it.
    obstacle_memory_s: float = 2.0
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
    caution_margin_m: float = 0.3
    v2i_fresh_s: float = 0.5
    # Growth of a predicted obstacle's position sigma (m per s of prediction), and how many
    # sigmas are added to the safety distance.
    prediction_sigma_rate_mps: float = 0.2
    prediction_sigmas: float = 1.0
    # Camera tracks within the rover's radius plus this of its estimated position are the rover
    # (its box centre maps beyond it on the ground: the rover is taller than the RC car the MLR
    # was fitted on).
    self_detection_margin_m: float = 0.6
    # Above this commanded deceleration the command counts as brake onset in the metrics.
    brake_onset_decel_mps2: float = 0.5

    def validate(self, prefix: str = "controller") -> None:
        for f in dc.fields(self):
            v = getattr(self, f.name)
            if f.name in ("stop_at_path_end",):
                continue
            if f.name in ("stop_margin_m", "corridor_margin_m", "safety_distance_m", "slow_margin_s",
                          "resume_clear_s", "obstacle_memory_s", "at_rest_speed_mps", "overhead_clearance_m",
                          "caution_margin_m", "prediction_sigma_rate_mps", "prediction_sigmas", "phantom_half_width_m",
                          "self_detection_margin_m"):
                ok = v >= 0
            elif f.name == "slow_speed_fraction":
                ok = 0 < v <= 1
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


class CollisionAwareController(LeafSystem):
    """Inputs: ``ego_state`` [x, y, yaw, vx, vy, yaw_rate] (estimate), ``obstacles`` (ObstacleList).
    Outputs: ``command`` [accel, steer]; ``status`` (``ControllerStatus``)."""

    def __init__(self, config: ControllerConfig, path: Path, cruise_speed_mps: float,
                 ego: EgoGeometry, max_decel_mps2: float, max_accel_mps2: float,
                 stopping_distance, caution: str = "off", conflict_points=(), response_time_s: float = 0.15,
                 camera_position=None, v2i_coverage_m=(), name: str = "controller"):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._path = path
        self._cruise = cruise_speed_mps
        self._ego = ego
        self._max_decel = max_decel_mps2
        self._max_accel = max_accel_mps2
        self._stopping_distance = stopping_distance   # v -> distance from brake command to rest
        # caution: "off", "always" (onboard_cautious) or "when_v2i_stale" (connected_cautious).
        self._caution = caution
        self._conflict_s = [path.project(p)[0] for p in conflict_points]
        self._response = response_time_s              # dead time + lag + a control period
        # Per approach: how far along the hidden lane the pole camera sees (its V2I data vouches
        # for that stretch as of the message's capture time).
        self._v2i_coverage = [float(c) for c in v2i_coverage_m]
        # Where the infrastructure camera is (x, y, z), for telling its tracks of the rover itself.
        self._camera = None if camera_position is None else np.asarray(camera_position, float)
        self._ego_state = self.DeclareVectorInputPort("ego_state", 6)
        self._obstacles = self.DeclareAbstractInputPort("obstacles", AbstractValue.Make(ObstacleList()))
        # Optional: visible length of each hidden approach, and the V2I link's stats.
        self._visible = self.DeclareVectorInputPort("visible_length", max(1, len(conflict_points)))
        self._v2i = self.DeclareVectorInputPort("v2i_stats", len(V2iStats.get_fields()))
        x0 = ControllerState(np.zeros(len(ControllerState.get_fields())))
        x0.mode, x0.threat_id = Mode.CRUISE, ThreatMarker.NONE
        x0.free_distance_m = x0.min_gap_m = np.inf
        x0.last_demanded_s = -np.inf
        x0.threat_x = x0.threat_y = np.nan
        self._xd = self.DeclareDiscreteState(x0[:])
        # Obstacles remembered from earlier inputs, by (source, id).
        self._memory = self.DeclareAbstractState(AbstractValue.Make(ObstacleList()))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._remember)
        # Forced versions, for unit tests and stepping by hand.
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._remember)
        self.DeclareVectorOutputPort("command", 2, self._calc_command,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("status", len(ControllerStatus.get_fields()), self._calc_status,
                                     prerequisites_of_calc={self.xd_ticket()})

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
        return (ob.static or speed < self._config.at_rest_speed_mps
                or speed < self._config.moving_sigmas * ob.velocity_sigma)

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
            np.hypot(*ego_half) + np.hypot(half_b[:, 0], half_b[:, 1]) + 0.2 + 10 * 0.02)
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
        """Earliest predicted conflict with a moving obstacle: (time from now or inf, id, min gap)."""
        cfg = self._config
        ts = np.arange(0.0, cfg.horizon_s + 1e-9, cfg.prediction_step_s)
        ego = self._path.points_at(s_body + speed * ts)
        first, first_id, min_gap = math.inf, -1, math.inf
        for ob in obstacles:
            if self._at_rest(ob):
                continue
            ages = ts + (t_now - ob.stamp)
            centres = np.asarray(ob.p_W) + np.outer(ages, ob.v_W)
            # Prediction uncertainty grows with the age of the information.
            sigma = ob.position_sigma + cfg.prediction_sigma_rate_mps * np.maximum(ages, 0.0)
            gap = (np.linalg.norm(ego - centres, axis=1) - self._ego.radius - ob.radius
                   - cfg.prediction_sigmas * sigma)
            min_gap = min(min_gap, float(gap.min()))
            hit = gap < cfg.safety_distance_m
            if np.any(hit):
                t_c = float(ts[np.argmax(hit)])
                if t_c < first:
                    first, first_id = t_c, ob.id
        return first, first_id, min_gap

    def caution_speed(self, context, s_body: float, speed: float) -> float:
        """Speed limit from the hidden approaches (inf when none applies)."""
        cfg = self._config
        if self._caution == "off" or not self._conflict_s:
            return math.inf
        v2i_age = math.inf
        if self._caution == "when_v2i_stale" and self._v2i.HasValue(context):
            v2i_age = float(V2iStats(self._v2i.Eval(context)).data_age_s)
            if v2i_age <= cfg.v2i_fresh_s:
                return math.inf
        visible = self._visible.Eval(context) if self._visible.HasValue(context) else np.zeros(len(self._conflict_s))
        a = self._max_decel
        limit = math.inf
        s_front = s_body + self._ego.half_length_m
        for k, (s_c, seen) in enumerate(zip(self._conflict_s, visible)):
            D = s_c - s_front - cfg.phantom_half_width_m    # to where the phantom's lane begins
            clear = D + 2 * self._ego.half_length_m + 2 * cfg.phantom_half_width_m + 0.2
            if clear < 0:
                continue                                   # the rover's rear is past the lane
            if D < cfg.caution_margin_m and speed > 0.05:
                continue                                   # committed: braking now stops in the lane
            if k < len(self._v2i_coverage) and math.isfinite(v2i_age):
                seen = max(seen, self._v2i_coverage[k] - cfg.phantom_speed_mps * v2i_age)
            # Until the phantom, from the edge of what is observed, reaches the rover's side.
            t_phantom = max(seen - self._ego.half_width_m, 0.0) / max(cfg.phantom_speed_mps, 1e-6)
            if self._time_to_drive(clear, speed) < t_phantom:
                continue                                   # through before a phantom could come
            room = max(D - cfg.caution_margin_m, 0.0)
            # v t_r + v^2 / (2a) <= room
            tr = self._response
            v = -a * tr + math.sqrt((a * tr) ** 2 + 2 * a * room)
            limit = min(limit, v)
        return limit

    def _time_to_drive(self, d: float, v0: float) -> float:
        """Time to cover d from speed v0: the response time at v0, then the comfort acceleration
        up to cruise (what the rover does once caution lets it go)."""
        a = min(self._config.comfort_accel_mps2, self._max_accel)
        v_top = max(self._cruise, v0)
        rest = d - v0 * self._response
        if rest <= 0.0:
            return d / max(v0, 1e-9)
        d_acc = (v_top * v_top - v0 * v0) / (2 * a)
        if rest <= d_acc:
            return self._response + (math.sqrt(v0 * v0 + 2 * a * rest) - v0) / a
        return self._response + (v_top - v0) / a + (rest - d_acc) / v_top

    # -- update ----------------------------------------------------------------------------------

    def _merged_obstacles(self, context) -> list:
        """The current input plus remembered obstacles it no longer contains; obstacles whose
        bottom is above the rover (a ceiling, a lintel, a sign) are not in its way."""
        clear = self._ego.height_m + self._config.overhead_clearance_m
        t = context.get_time()
        cfg = self._config
        px, py, _, vx, vy, _ = self._ego_state.Eval(context)
        current = [o for o in self._obstacles.Eval(context)
                   if o.z_range[0] <= clear and not self._is_self(o, px, py, vx, vy, t)]
        keys = {(o.source, o.id) for o in current}
        for o in context.get_abstract_state(self._memory).get_value():
            if (o.source, o.id) in keys:
                continue
            # Kept for good only when known to stand still: a track whose speed is merely within
            # its uncertainty (a short-lived ghost of a passing car) is forgotten like a moving one.
            if self._known_at_rest(o) or t - o.stamp <= cfg.obstacle_memory_s:
                current.append(o)
        return current

    def _is_self(self, ob, px: float, py: float, vx: float, vy: float, t: float) -> bool:
        """The pole camera sees the rover too: a camera track where the rover is is the rover
        itself (self-detection), not an obstacle; so is one a little further out that moves with
        it (the rover's image blob can split in two near the camera)."""
        if ob.source != "camera":
            return False
        p = ob.predicted_center(t)
        d = math.hypot(p[0] - px, p[1] - py)
        if self._camera is not None:
            # The camera maps the rover's image box centre to the ground where its ray through
            # the rover's mid-height lands: beyond the rover, away from the camera, by a factor
            # H / (H - h/2) of the horizontal distance (0.8 m at 8 m). Measure to that segment.
            c, H = self._camera[:2], self._camera[2]
            h = min(self._ego.height_m / 2, 0.9 * H)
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
        state.get_mutable_abstract_state(self._memory).set_value(
            ObstacleList(tuple(self._merged_obstacles(context))))

    def _update(self, context, discrete_state):
        cfg = self._config
        x = ControllerState(context.get_discrete_state(self._xd).get_value().copy())
        mode_prev, last_high = int(x.mode), x.last_demanded_s
        px, py, yaw, vx, vy, _ = self._ego_state.Eval(context)
        obstacles = self._merged_obstacles(context)
        t = context.get_time()
        speed = math.cos(yaw) * vx + math.sin(yaw) * vy
        s_body, _ = self._path.project((px, py))

        free, static_id = self.free_distance(s_body, obstacles)
        if cfg.stop_at_path_end:
            to_goal = self._path.length - (s_body + self._ego.half_length_m) + cfg.stop_margin_m
            if to_goal < free:
                free, static_id = to_goal, ThreatMarker.GOAL
        t_conflict, moving_id, min_gap = self.moving_risk(t, s_body, max(speed, 0.0), obstacles)

        v = max(speed, 0.0)
        need = self.stopping_need(v)
        mode, threat = Mode.CRUISE, ThreatMarker.NONE
        if free <= need:
            mode, threat = Mode.STOP, static_id
        if math.isfinite(t_conflict):
            t_stop = self._stopping_distance(v) / max(v, 0.1)
            risk_mode = Mode.SLOW if t_conflict > t_stop + cfg.slow_margin_s else Mode.STOP
            if risk_mode > mode:
                mode, threat = risk_mode, moving_id
        # Hysteresis: relax to a lower mode only after resume_clear_s without the higher one.
        if mode >= mode_prev:
            last_high = t
        elif t - last_high < cfg.resume_clear_s:
            mode, threat = mode_prev, int(x.threat_id)
        else:
            last_high = t

        v_caution = self.caution_speed(context, s_body, max(speed, 0.0))
        if mode == Mode.STOP:
            accel = -self._max_decel
        else:
            target = self._cruise * (cfg.slow_speed_fraction if mode == Mode.SLOW else 1.0)
            if v_caution < target:
                target = v_caution
                mode = max(mode, Mode.SLOW)
                threat = threat if threat >= 0 else ThreatMarker.CAUTION
            accel = cfg.speed_gain_per_s * (target - speed)
            accel = min(max(accel, -cfg.comfort_accel_mps2), min(cfg.comfort_accel_mps2, self._max_accel))
            if speed > v_caution + 0.02:
                # The caution limit is the fastest speed from which the rover can still stop
                # short of the hidden lane: above it, only full braking keeps that true.
                accel = -self._max_decel
        steer = pure_pursuit_steer(px, py, yaw, self._path, cfg.lookahead_m, self._ego.wheelbase_m)
        ob = next((o for o in obstacles if o.id == threat), None)
        at_rest = threat == ThreatMarker.GOAL or (ob is not None and self._at_rest(ob))
        # Will it stay (a lasting stop for it may end a run), not merely a track at rest within
        # its uncertainty (a car that will move on)?
        stays = threat == ThreatMarker.GOAL or (ob is not None and self._known_at_rest(ob))
        where = ob.predicted_center(t) if ob is not None else (x.threat_x, x.threat_y)
        x.accel, x.steer, x.mode, x.threat_id = accel, steer, int(mode), int(threat)
        x.free_distance_m, x.min_gap_m, x.last_demanded_s = free, min_gap, last_high
        x.threat_at_rest, x.threat_x, x.threat_y, x.threat_stays = float(at_rest), where[0], where[1], float(stays)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(x[:])

    def _calc_command(self, context, output):
        x = ControllerState(context.get_discrete_state(self._xd).get_value())
        output.SetFromVector([x.accel, x.steer])

    def _calc_status(self, context, output):
        x = ControllerState(context.get_discrete_state(self._xd).get_value())
        status = ControllerStatus(np.zeros(len(ControllerStatus.get_fields())))
        status.mode, status.threat_id = x.mode, x.threat_id
        status.free_distance_m, status.min_predicted_gap_m = min(x.free_distance_m, 1e3), min(x.min_gap_m, 1e3)
        status.threat_at_rest, status.threat_x, status.threat_y = x.threat_at_rest, x.threat_x, x.threat_y
        status.threat_stays = x.threat_stays
        output.SetFromVector(status[:])


def _rectangles_overlap(centres, headings, half, c_b, yaw_b, half_b) -> np.ndarray:
    """Separating-axis test of rectangles A (centres (N, 2), headings (N,), common half extents)
    against rectangles B (centres (M, 2), yaws (M,), half extents (M, 2)): (N, M), True where
    they overlap."""
    ua = np.stack([np.cos(headings), np.sin(headings)], axis=1)[:, None, :]       # (N, 1, 2)
    va = np.stack([-ua[..., 1], ua[..., 0]], axis=-1)
    ub = np.stack([np.cos(yaw_b), np.sin(yaw_b)], axis=1)[None, :, :]             # (1, M, 2)
    vb = np.stack([-ub[..., 1], ub[..., 0]], axis=-1)
    d = c_b[None, :, :] - centres[:, None, :]                                      # (N, M, 2)
    hb0, hb1 = half_b[None, :, 0], half_b[None, :, 1]
    overlap = np.ones(d.shape[:2], dtype=bool)
    for axis in (ua, va, ub, vb):
        ra = half[0] * np.abs(np.sum(ua * axis, -1)) + half[1] * np.abs(np.sum(va * axis, -1))
        rb = hb0 * np.abs(np.sum(ub * axis, -1)) + hb1 * np.abs(np.sum(vb * axis, -1))
        overlap &= np.abs(np.sum(d * axis, -1)) <= ra + rb
    return overlap
