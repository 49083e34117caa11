"""What physics allows at a blind corner: when the rover can first know of each agent, and
whether it can then still stop short of the conflict zone or clear it ahead of the agent.

Computed from the configs alone (no simulation): the rover drives +x along y = 0 at its cruise
speed until it reacts; an agent drives its path with its profile (motion.py); the static scene
is the world's collision geometry (the generated junction's walls and parked cars, or the world
file's, plus the scenario's static objects).

* ``first_observation``: per sensor channel (``SensorChannel``: onboard lidar, onboard stereo,
  pole camera), the first time the channel's rule (visibility.py) observes the agent: sight
  line past the static scene, field of view, range and, for a lidar, the ring count above the
  ground cut. ``ChannelTiming`` adds the channel's pipeline latency (``Latency``, named terms)
  and says what held the observation back.
* ``Conflict``: the conflict zone on the rover's path — from the agent footprint's near edge
  less ``safety_distance_m`` to its far edge — and, at constant speeds, when the rover's front
  enters it and its rear clears it, when the agent's front comes within ``safety_distance_m`` of
  the rover's corridor and when its rear has left it.
* ``Expectation`` (``expect_agent``): the earliest time the rover can know of the agent (the
  policy's channels: onboard = lidar + stereo, connected = + pole camera), the room to the zone
  then, the stopping need (``stopping_distance`` v t_d + v tau - a tau^2 / 2 + v^2 / 2a of
  vehicle_forces.py, plus ``stop_margin_m``), and the verdicts: ``stop_feasible``,
  ``clear_feasible`` (its rear past the zone at cruise before the agent arrives),
  ``yield_feasible`` (full braking from then keeps its front short of the zone until the agent
  has left it: it need not stop short to let it pass), ``agent_passes_first`` (no conflict at
  all), ``avoidable`` (any of them) and ``expected_class``.
* ``expect_case(scenario)``: the same for every agent of a scenario (``case_of`` builds the
  ``Case``), each agent on its own (one stop short of the first conflict holds for all).

Each channel's latency is perception/pipeline_latency.py's ``channel_latencies``. When both stopping short and clearing are feasible the class says so ("stops short or
goes through"): which one the controller picks is its own rule, not physics. Caution (the
cautious policies' speed limit) is not modelled: it only slows the rover.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from lbdrake.analysis.model_boxes import BodyExtent, Box, model_boxes, read_boxes
from lbdrake.analysis.motion import AgentMotion, RoverMotion, agent_arc_lengths, braking_travel
from lbdrake.analysis.visibility import CameraRule, LidarRule, Occluders, View
from lbdrake.control.path import Path
from lbdrake.control.policy import Policy
from lbdrake.geometry.camera import camera_rotation
from lbdrake.paths import resolve_model_uri
from lbdrake.perception.pipeline_latency import Latency, channel_latencies, stereo_used  # noqa: F401
from lbdrake.vehicle.stages import FOAM_BLOCK_MODEL
from lbdrake.vehicle.vehicle_forces import VehicleDynamicsConfig, stopping_distance
from lbdrake.worlds.junction import GENERATED_WORLD, generate

# Time step of the search for a first observation (refined by bisection to _REFINE_S).
SEARCH_STEP_S = 0.005
_REFINE_S = 1e-6
_CHUNK = 48


@dc.dataclass(frozen=True)
class SensorChannel:
    """A sensor and its detection rule. Onboard: its frame S in the rover's body frame B (X_BS);
    world-fixed: in the world frame. ``low_m``: the lowest point of an agent that counts (the
    detector's ground cut; 0 for the pole camera's foreground detection)."""

    name: str
    rule: LidarRule | CameraRule
    R_BS: np.ndarray
    p_BS: np.ndarray
    onboard: bool
    latency: Latency
    low_m: float = 0.0

    def view(self, rover: RoverMotion, agent: AgentMotion, occluders: Occluders, t) -> View:
        """What the channel sees of the agent at times t (N,)."""
        t = np.atleast_1d(np.asarray(t, float))
        p_WS = np.broadcast_to(self.p_BS, (len(t), 3)).copy()
        if self.onboard:  # the rover drives along +x, yaw 0: R_WB = I
            p_WS[:, 0] += rover.body_x(t)
        p_W = agent.body_points(t, self.low_m)
        o = p_WS[:, None, None, :]
        visible = occluders.clear(o, p_W)
        p_S = (p_W - o) @ self.R_BS  # R_WS = R_BS: rows of R_SW applied
        return self.rule.view(p_S, visible)


def lidar_channel(lidar_cfg, ground_cut_m: float, min_rings: int, latency: Latency) -> SensorChannel:
    """The rover's lidar (a LidarConfig: preset, overrides, mount, fov_center_deg)."""
    spec = lidar_cfg.resolved()
    X_BS = lidar_cfg.mount.transform()
    rule = LidarRule(
        elevations_rad=np.sort(np.radians(spec.elevations_deg)),
        min_range_m=spec.min_range_m,
        max_range_m=spec.max_range_m,
        horizontal_fov_rad=math.radians(spec.horizontal_fov_deg),
        fov_center_rad=math.radians(lidar_cfg.fov_center_deg),
        ground_cut_m=ground_cut_m,
        min_rings=int(min_rings),
    )
    return SensorChannel("lidar", rule, X_BS.rotation().matrix(), X_BS.translation(), True, latency, ground_cut_m)


def stereo_channel(stereo_cfg, ground_cut_m: float, latency: Latency) -> SensorChannel:
    """The rover's stereo camera (StereoCameraConfig): its left camera's frustum and depth range."""
    X_BC = stereo_cfg.X_BC_left()
    rule = CameraRule(
        math.tan(math.radians(stereo_cfg.hfov_deg) / 2),
        math.tan(math.radians(stereo_cfg.vfov_deg) / 2),
        stereo_cfg.min_depth_m,
        stereo_cfg.max_depth_m,
        range_is_depth=True,
    )
    return SensorChannel("stereo", rule, X_BC.rotation().matrix(), X_BC.translation(), True, latency, ground_cut_m)


def pole_camera_channel(camera_cfg, latency: Latency) -> SensorChannel:
    """The pole camera (PoleCameraConfig): frustum and range from its pose, as the oracle's."""
    tan_h = math.tan(math.radians(camera_cfg.hfov_deg) / 2)
    rule = CameraRule(
        tan_h, tan_h * camera_cfg.height / camera_cfg.width, 0.0, camera_cfg.max_range_m, range_is_depth=False
    )
    R_WC = camera_rotation(camera_cfg.position, camera_cfg.look_at).matrix()
    return SensorChannel("pole_camera", rule, R_WC, np.asarray(camera_cfg.position, float), False, latency, 0.0)


# ------------------------------------------------------------------------------------------------
# First observation


@dc.dataclass(frozen=True)
class ChannelTiming:
    """When a channel first observes an agent (inf: not within the search window) and why not
    earlier. ``limited_by``: "sight line", "field of view", "range" or "rings (at most n < m)"."""

    channel: str
    first_in_sight_s: float
    first_observed_s: float
    latency: Latency
    max_rings: int | None
    limited_by: str

    @property
    def known_s(self) -> float:
        """When the rover can act on it: the observation plus the pipeline's latency."""
        return self.first_observed_s + self.latency.total_s


def _views(channel: SensorChannel, rover, agent, occluders, t: np.ndarray) -> View:
    parts = [channel.view(rover, agent, occluders, t[k : k + _CHUNK]) for k in range(0, len(t), _CHUNK)]
    rings = None if parts[0].rings is None else np.concatenate([p.rings for p in parts])
    fields = ("in_sight", "in_fov", "in_range", "observed")
    return View(*(np.concatenate([getattr(p, f) for p in parts]) for f in fields), rings=rings)


def _refine(flag, t_false: float, t_true: float) -> float:
    """The first time ``flag`` holds between a time it does not and one it does (bisection)."""
    while t_true - t_false > _REFINE_S:
        mid = 0.5 * (t_false + t_true)
        t_false, t_true = (t_false, mid) if flag(mid) else (mid, t_true)
    return t_true


def _first(flags: np.ndarray, t: np.ndarray, flag) -> float:
    if not flags.any():
        return math.inf
    k = int(np.argmax(flags))
    return float(t[0]) if k == 0 else _refine(flag, float(t[k - 1]), float(t[k]))


def _limited_by(channel: SensorChannel, v: View, upto: np.ndarray) -> str:
    """What held the observation back at the times ``upto``: the first of the rule's conditions
    (sight line, field of view, range, rings) that none of them meets."""
    if not v.in_sight[upto].any():
        return "sight line"
    if not v.in_fov[upto].any():
        return "field of view"
    if not v.in_range[upto].any():
        return "range"
    if v.rings is not None:
        return f"rings (at most {int(v.rings[upto].max())} < {channel.rule.min_rings})"
    return "range"


def _in_windows(t, windows) -> np.ndarray:
    t = np.asarray(t, float)
    out = np.zeros(t.shape, bool)
    for a, b in windows:
        out |= (t >= a) & (t < b)
    return out


def first_observation(
    channel: SensorChannel,
    rover: RoverMotion,
    agent: AgentMotion,
    occluders: Occluders,
    t_max: float,
    step_s: float = SEARCH_STEP_S,
    outages=(),
) -> ChannelTiming:
    """The channel's first observation of the agent within [0, t_max]: searched at ``step_s``,
    its edge refined by bisection. ``outages``: [start, end) windows of capture time in which the
    channel delivers nothing (a fault: blackout, frozen data, a link outage)."""
    t = np.linspace(0.0, max(t_max, 0.0), max(2, int(math.ceil(max(t_max, 0.0) / step_s)) + 1))
    v = _views(channel, rover, agent, occluders, t)

    def flag(name):
        return lambda s: bool(getattr(channel.view(rover, agent, occluders, [s]), name)[0])

    def delivered(s):
        return flag("observed")(s) and not _in_windows(s, outages)

    t_sight = _first(v.in_sight, t, flag("in_sight"))
    t_obs = _first(v.observed & ~_in_windows(t, outages), t, delivered)
    if outages and t_obs > _first(v.observed, t, flag("observed")):
        limited = "a fault (" + ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in outages) + ")"
    elif t_obs == 0.0:
        limited = "nothing (observed from the start)"
    elif math.isfinite(t_obs):
        # Just before the first observation: the condition that was still missing.
        just_before = channel.view(rover, agent, occluders, [t_obs - 2 * _REFINE_S])
        limited = _limited_by(channel, just_before, np.ones(1, bool))
    else:
        limited = _limited_by(channel, v, np.ones(len(t), bool))
    max_rings = None if v.rings is None else int(v.rings[v.in_sight].max(initial=0))
    return ChannelTiming(channel.name, t_sight, t_obs, channel.latency, max_rings, limited)


# ------------------------------------------------------------------------------------------------
# The conflict zone


@dc.dataclass(frozen=True)
class Conflict:
    """Where and when the agent's lane and the rover's path conflict, at constant speeds."""

    lane_x_m: float
    side: float  # +1: the agent comes from +y, -1: from -y
    zone_near_x_m: float  # the rover's front must stay short of it
    zone_far_x_m: float  # the rover's rear must be past it to be clear
    corridor_half_width_m: float  # rover half width + safety distance
    rover_enters_s: float
    rover_clears_s: float
    agent_arrives_s: float  # its front within safety_distance_m of the rover's corridor
    agent_leaves_s: float  # its rear past the corridor on the other side


def _crossing(path: Path) -> tuple[float, float, float]:
    """(arc length, x, heading) where a path crosses y = 0 (ValueError if it does not)."""
    for k in range(len(path.points) - 1):
        (x0, y0), (x1, y1) = path.points[k], path.points[k + 1]
        if y0 != y1 and min(y0, y1) <= 0.0 <= max(y0, y1):
            f = y0 / (y0 - y1)
            s = float(path.s_points[k] + f * (path.s_points[k + 1] - path.s_points[k]))
            return s, float(x0 + f * (x1 - x0)), path.heading_at(s)
    raise ValueError("the agent's path does not cross the rover's path (y = 0)")


def conflict_of(rover: RoverMotion, agent: AgentMotion, safety_distance_m: float) -> Conflict:
    s_cross, lane_x, heading = _crossing(agent.path)
    if abs(math.cos(heading)) > 1e-6:
        raise ValueError(
            f"{agent.name}: its path must cross the rover's at a right angle (heading {math.degrees(heading):.1f} deg)"
        )
    side = -math.copysign(1.0, math.sin(heading))
    left_x = -math.sin(heading)  # world x of the agent's body y axis
    e = agent.extent
    xs = sorted(lane_x + left_x * (e.centre_y_m + k * e.half_width_m) for k in (-1.0, 1.0))
    near, far = xs[0] - safety_distance_m, xs[1]
    w = rover.extent.half_width_m + abs(rover.extent.centre_y_m) + safety_distance_m
    return Conflict(
        lane_x_m=lane_x,
        side=side,
        zone_near_x_m=near,
        zone_far_x_m=far,
        corridor_half_width_m=w,
        rover_enters_s=rover.time_front_at(near),
        rover_clears_s=rover.time_rear_at(far),
        agent_arrives_s=agent.time_body_at(s_cross - w - e.front_m),
        agent_leaves_s=agent.time_body_at(s_cross + w + e.rear_m),
    )


# ------------------------------------------------------------------------------------------------
# A case and its expectation


@dc.dataclass(frozen=True)
class Case:
    """Everything the expectation needs, derived from a scenario (``case_of``) or built by hand."""

    policy: str
    rover: RoverMotion
    agents: tuple[AgentMotion, ...]
    occluders: Occluders
    channels: tuple[SensorChannel, ...]  # the policy's
    dynamics: VehicleDynamicsConfig  # the rover's
    friction_mu: float
    stop_margin_m: float
    safety_distance_m: float
    # Per channel name, [start, end) windows in which a fault keeps its data from the rover.
    outages: dict = dc.field(default_factory=dict)

    @property
    def stopping_distance_m(self) -> float:
        """From a full-brake command at the rover's cruise speed to standstill."""
        return stopping_distance(self.rover.speed_mps, self.dynamics, self.friction_mu)


@dc.dataclass(frozen=True)
class Expectation:
    """What physics allows for one agent, with every number that led to it (times in s from the
    start, positions in m along x)."""

    agent: str
    policy: str
    channels: tuple[ChannelTiming, ...]
    conflict: Conflict
    speed_mps: float
    known_s: float  # the earliest time the rover can act on the agent (inf: never)
    known_by: str  # the channel that gives it ("" if none)
    front_x_at_known_m: float  # the rover's front then (nan if never)
    room_m: float  # from its front then to the conflict zone (-inf if never)
    stopping_distance_m: float
    stop_need_m: float  # stopping distance + stop margin
    stop_feasible: bool
    clear_slack_s: float  # the agent's arrival less the rover's clearing (>= 0: clears)
    clear_feasible: bool
    # Full braking from known_s keeps its front short of the zone until the agent has left it:
    # the front's distance to the zone then (>= 0: it lets the agent pass; -inf if never known).
    yield_room_m: float
    yield_feasible: bool
    agent_passes_first: bool  # its rear leaves before the rover's front enters the zone
    avoidable: bool
    # "stops short", "goes through", "stops short or goes through" (both possible: the controller
    # chooses), "brakes and lets it pass", "no conflict: the agent passes first" or
    # "unavoidable: <reason>".
    expected_class: str

    @property
    def summary(self) -> str:
        """A short form of the class with its deciding numbers (for a table)."""
        if self.expected_class == "stops short or goes through":
            return f"stop/go ({self.room_m:.2f}>={self.stop_need_m:.2f} m, {self.clear_slack_s:+.2f} s)"
        if self.expected_class == "stops short":
            return f"stops short ({self.room_m:.2f}>={self.stop_need_m:.2f} m)"
        if self.expected_class == "goes through":
            return f"goes through ({self.clear_slack_s:+.2f} s)"
        if self.agent_passes_first:
            return "no conflict (agent first)"
        if self.yield_feasible:
            return f"brakes, lets it pass ({self.yield_room_m:+.2f} m)"
        if not math.isfinite(self.known_s):
            return "unavoidable: never seen"
        return f"unavoidable ({self.room_m:.2f}<{self.stop_need_m:.2f} m)"

    def as_dict(self) -> dict:
        d = dc.asdict(self)
        d["summary"] = self.summary
        d["known_s"] = self.known_s if math.isfinite(self.known_s) else None
        return d


def _unavoidable_reason(timings, e: dict) -> str:
    if not math.isfinite(e["known_s"]):
        why = "; ".join(f"{c.channel}: {c.limited_by}" for c in timings) or "no sensor channel"
        return f"not observable before the rover reaches the conflict zone ({why})"
    return (
        f"known at {e['known_s']:.2f} s by {e['known_by']}: room {e['room_m']:.2f} m < need "
        f"{e['stop_need_m']:.2f} m, it would clear the zone {-e['clear_slack_s']:.2f} s after the agent "
        f"arrives, and full braking reaches the zone {-e['yield_room_m']:.2f} m before the agent has left"
    )


def _classify(timings, e: dict) -> str:
    if e["agent_passes_first"]:
        return "no conflict: the agent passes first"
    if e["stop_feasible"] and e["clear_feasible"]:
        return "stops short or goes through"
    if e["stop_feasible"]:
        return "stops short"
    if e["clear_feasible"]:
        return "goes through"
    if e["yield_feasible"]:
        return "brakes and lets it pass"
    return "unavoidable: " + _unavoidable_reason(timings, e)


def _yield_room(case: Case, c: Conflict, known: float) -> float:
    """The front's distance to the zone when the agent has left it, braking fully from ``known``."""
    rover = case.rover
    if c.agent_leaves_s <= known:
        return c.zone_near_x_m - float(rover.front_x(c.agent_leaves_s))
    if not math.isfinite(known):
        return -math.inf
    travel = float(braking_travel(rover.speed_mps, c.agent_leaves_s - known, case.dynamics, case.friction_mu))
    return c.zone_near_x_m - (float(rover.front_x(known)) + travel)


def expect_agent(case: Case, agent: AgentMotion) -> Expectation:
    """The expectation for one agent of the case."""
    rover = case.rover
    c = conflict_of(rover, agent, case.safety_distance_m)
    # Observing later than this cannot help: the rover is in the zone, or the agent has gone.
    deadline = min(c.rover_enters_s, c.agent_leaves_s)
    timings = tuple(
        first_observation(ch, rover, agent, case.occluders, deadline, outages=tuple(case.outages.get(ch.name, ())))
        for ch in case.channels
    )
    best = min(timings, key=lambda ct: ct.known_s, default=None)
    known = best.known_s if best is not None else math.inf
    e = dict(known_s=known, known_by=best.channel if best is not None and math.isfinite(known) else "")
    e["front_x_at_known_m"] = float(rover.front_x(known)) if math.isfinite(known) else math.nan
    e["room_m"] = c.zone_near_x_m - e["front_x_at_known_m"] if math.isfinite(known) else -math.inf
    e["stop_need_m"] = case.stopping_distance_m + case.stop_margin_m
    e["stop_feasible"] = bool(e["room_m"] >= e["stop_need_m"])
    e["clear_slack_s"] = c.agent_arrives_s - c.rover_clears_s
    e["clear_feasible"] = bool(e["clear_slack_s"] >= 0.0)
    e["yield_room_m"] = _yield_room(case, c, known)
    e["yield_feasible"] = bool(e["yield_room_m"] >= 0.0)
    e["agent_passes_first"] = bool(c.agent_leaves_s <= c.rover_enters_s)
    e["avoidable"] = any(e[k] for k in ("stop_feasible", "clear_feasible", "yield_feasible", "agent_passes_first"))
    return Expectation(
        agent=agent.name,
        policy=case.policy,
        channels=timings,
        conflict=c,
        speed_mps=rover.speed_mps,
        stopping_distance_m=case.stopping_distance_m,
        expected_class=_classify(timings, e),
        **e,
    )


@dc.dataclass(frozen=True)
class CaseExpectation:
    """Every agent's expectation. The case is avoidable when each agent is; its class is the
    first unavoidable agent's, else the first that needs the rover to brake (stop short or let
    it pass), else the first agent's."""

    policy: str
    agents: tuple[Expectation, ...]

    @property
    def avoidable(self) -> bool:
        return all(e.avoidable for e in self.agents)

    @property
    def deciding(self) -> Expectation | None:
        must_brake = ("stops short", "brakes and lets it pass")
        for test in (lambda e: not e.avoidable, lambda e: e.expected_class in must_brake, lambda e: True):
            for e in self.agents:
                if test(e):
                    return e
        return None

    @property
    def expected_class(self) -> str:
        e = self.deciding
        return "no agent" if e is None else e.expected_class

    @property
    def summary(self) -> str:
        e = self.deciding
        if e is None:
            return "no agent"
        return e.summary if len(self.agents) == 1 else f"{e.agent}: {e.summary}"

    def as_dict(self) -> dict:
        return {
            "policy": self.policy,
            "avoidable": self.avoidable,
            "expected_class": self.expected_class,
            "summary": self.summary,
            "agents": [e.as_dict() for e in self.agents],
        }

    def get(self, key: str, default=None):
        """Mapping-style access to ``as_dict()`` (the family table reads it so)."""
        return self.as_dict().get(key, default)


def expect(case: Case) -> CaseExpectation:
    return CaseExpectation(case.policy, tuple(expect_agent(case, a) for a in case.agents))


def expect_case(scenario) -> CaseExpectation:
    """The physics expectation of a loaded Scenario (lbdrake.scenario.load_scenario)."""
    return expect(case_of(scenario))


# ------------------------------------------------------------------------------------------------
# From a scenario (duck-typed: this package does not import lbdrake.scenario)


def policy_channels(scenario) -> tuple[SensorChannel, ...]:
    """The channels the scenario's policy and perception source give the rover: onboard, the
    first lidar and the stereo camera (on the oracle reference when it models it); connected,
    the pole camera too."""
    s = scenario
    lat = channel_latencies(s)
    if s.perception_source == "oracle":
        cut, rings = s.oracle.lidar_ground_clearance_m, s.oracle.lidar_min_rings
    else:
        cut, rings = s.obstacle_detector.ground_clearance_m, s.obstacle_detector.min_rings
    out = [lidar_channel(s.ego.lidars[0], cut, rings, lat["lidar"])]
    if stereo_used(s):
        out.append(stereo_channel(s.ego.stereo, cut, lat["stereo"]))
    if Policy.of(s.policy).connected:
        out.append(pole_camera_channel(s.infrastructure_camera, lat["pole_camera"]))
    return tuple(out)


def world_boxes(scenario) -> list[Box]:
    """The static scene's collision boxes: the world (generated from ``junction`` or read from
    its file) and the static objects at their poses."""
    text = (
        generate(scenario.junction).sdf
        if scenario.world == GENERATED_WORLD
        else resolve_model_uri(scenario.world).read_text()
    )
    boxes = read_boxes(text, where=str(scenario.world))
    for obj in scenario.static_objects:
        x, y, yaw_deg = obj.pose
        boxes += [b.placed(x, y, math.radians(yaw_deg)) for b in model_boxes(obj.model)]
    return boxes


def _rover_motion(ego) -> RoverMotion:
    pts = np.asarray(ego.path, float)
    if np.any(np.abs(pts[:, 1]) > 1e-9) or np.any(np.diff(pts[:, 0]) <= 0.0):
        raise ValueError(f"the analysis needs the rover's path straight along +x at y = 0, got {ego.path}")
    return RoverMotion(
        float(pts[0, 0] + ego.start_s_m), float(ego.cruise_speed_mps), BodyExtent.of(model_boxes(ego.model))
    )


def agent_motion(agent, mu: float, t_max: float) -> AgentMotion:
    """An AgentConfig's motion (its model's extent, with the foam block when it carries one)."""
    boxes = model_boxes(agent.model) + (model_boxes(FOAM_BLOCK_MODEL) if agent.foam_block else [])
    extent = BodyExtent.of(boxes)
    path = Path(agent.path)
    t, s = agent_arc_lengths(
        path, agent.start_s_m - extent.front_m, agent.speed_mps, agent.profile, agent.dynamics, mu, t_max
    )
    return AgentMotion(agent.name, path, extent, t, s)


def case_of(scenario) -> Case:
    """The Case of a loaded Scenario (its junction followed: lbdrake.scenario.load_scenario)."""
    s = scenario
    rover = _rover_motion(s.ego)
    horizon = s.simulation.duration_s + 10.0
    return Case(
        policy=s.policy,
        rover=rover,
        agents=tuple(agent_motion(a, s.friction_mu, horizon) for a in s.agents),
        occluders=Occluders.of(world_boxes(s)),
        channels=policy_channels(s),
        dynamics=s.ego.dynamics,
        friction_mu=s.friction_mu,
        stop_margin_m=s.controller.stop_margin_m,
        safety_distance_m=s.controller.safety_distance_m,
    )
