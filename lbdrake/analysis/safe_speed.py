"""The highest speed at which the rover can always stop or clear, along its path: v*(s).

At every body position s (every ``step_m`` along the rover's path) and for every agent class of
the scenario (height, design speed, half width), each hidden approach's lane is checked with the
occlusion monitor's own rule (perception/occlusion_monitor.py: sight line through the static
scene, and a sensor able to detect that phantom there — for a lidar, enough beams of its table
above the ground cut within range and field of view; for a camera, its frustum and depth range).
What the rover's sensors vouch for, plus for the connected policies the pole camera's coverage of
the lane less what a phantom covers while its data may age before caution takes over
(``v2i_fresh_s``; the link's latency counts in that age: a latency beyond it leaves the camera
nothing to vouch for) and while the camera confirms it, is the lane a phantom cannot be on. The phantom waits just beyond it.

The speed limit is control/caution.py's ``caution_limit`` — the computation the cautious
policies apply at run time — at the rover's own speed: v is safe when the rover gets through
before the phantom could reach it, or can stop ``caution_margin_m`` short from v once it could
know of the phantom (the detection latency of the onboard channel that would learn of it first,
counted from when it comes into that channel's own view; then the response time = dead time +
lag + a control period; the brake's deceleration). v*(s) is the highest speed with
every speed up to it safe (a speed band that is safe only because it is fast enough to get
through is reported apart: ``through_from_mps``). Past the point where it can no longer stop
short (``committed``) the rover goes on: v*(s) is not defined there."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from lbdrake.control.caution import (
    CLEAR_EXTRA_M,
    CautionLimit,
    Phantom,
    RoverLimits,
    caution_limit,
    detection_delay_s,
    lane_vouched_m,
    time_to_drive,
)

# Speeds searched for the fastest safe one (m/s): up to this, in steps of SPEED_STEP_MPS.
MAX_SPEED_MPS = 5.0
SPEED_STEP_MPS = 0.01


@dc.dataclass(frozen=True)
class AgentClass:
    """A kind of agent that may come down a hidden approach."""

    name: str
    height_m: float
    speed_mps: float
    half_width_m: float
    half_length_m: float = 0.0  # along its lane (0: it comes into view all at once)

    @property
    def phantom(self) -> Phantom:
        return Phantom(self.speed_mps, self.half_width_m, self.half_length_m)


@dc.dataclass(frozen=True)
class Coverage:
    """What vouches for the lanes: the rover's sensors (an occlusion monitor), and per approach
    the pole camera's coverage (m along the lane; empty: none) with the data age it may have."""

    monitor: object  # an OcclusionMonitor, or its LaneVisibility
    camera_coverage_m: tuple[float, ...] = ()
    camera_age_s: float = math.inf
    camera_confirmation_s: float = 0.0
    # Per monitor coverage (its channel_names' order): the channel's detection latency
    # (perception/pipeline_latency.py's channel_detection_s; empty: the rover's slowest for all).
    channel_detection_s: tuple[float, ...] = ()


@dc.dataclass
class Profile:
    """v*(s) of one policy for one agent class, with what binds it at each s."""

    policy: str
    agent: AgentClass
    s: np.ndarray  # body arc length along the rover's path (m)
    xy: np.ndarray  # (N, 2) body position
    v_star: np.ndarray  # (N,) m/s, NaN where committed or past every lane
    through_from: np.ndarray  # (N,) the slowest speed that gets through (inf: none up to the cap)
    binding: list[str]  # per s: "stop short (approach)", "through", "committed", "past"
    seen_m: np.ndarray  # (N, approaches) lane vouched for
    room_m: np.ndarray  # (N, approaches) room to stop short of the phantom's lane, margin taken
    # (N, approaches) from a phantom's front at the edge of seen_m to its track (caution's t_d)
    detection_s: np.ndarray | None = None

    def cruise_limit(self) -> tuple[float, int]:
        """The safe cruise speed over the approach (the smallest v*) and the index where it binds."""
        ok = np.flatnonzero(np.isfinite(self.v_star))
        if not len(ok):
            return math.inf, -1
        k = ok[len(ok) - 1 - np.argmin(self.v_star[ok][::-1])]  # the one nearest the junction
        return float(self.v_star[k]), int(k)


def speed_limit(limits: list[CautionLimit | None], speeds: np.ndarray) -> tuple[float, float]:
    """(v*, slowest speed that gets through) from the per-approach limits at each candidate
    speed (``limits[i]``: the approaches' limits when driving at speeds[i]). A speed is safe when
    every approach's limit is at least it."""
    safe = np.array([all(lim.speed_mps >= v - 1e-12 for lim in row) for row, v in zip(limits, speeds)])
    unsafe = np.flatnonzero(~safe)
    v_star = float(speeds[-1]) if not len(unsafe) else (float(speeds[unsafe[0] - 1]) if unsafe[0] > 0 else 0.0)
    through = [i for i in range(len(speeds)) if safe[i] and all(lim.binding != "stop short" for lim in limits[i])]
    return v_star, float(speeds[through[0]]) if through else math.inf


def limits_at(
    D: np.ndarray,
    seen: np.ndarray,
    speed: float,
    rover: RoverLimits,
    phantom: Phantom,
    margin_m: float,
    detection_s: np.ndarray | None = None,
) -> list[CautionLimit]:
    """Every approach's caution limit at one state (distances to the conflict points ``D``;
    ``detection_s``: each one's t_d, default the rover's)."""
    t_d = [None] * len(D) if detection_s is None else [float(t) for t in detection_s]
    return [caution_limit(float(d), float(v), speed, rover, phantom, margin_m, t) for d, v, t in zip(D, seen, t_d)]


def body_pose(path, s_body: float, z_WB: float) -> RigidTransform:
    """X_WB of the rover's body at arc length s_body of its path, level, at height z_WB."""
    xy = path.point_at(float(s_body))
    return RigidTransform(RollPitchYaw(0.0, 0.0, path.heading_at(float(s_body))), [xy[0], xy[1], z_WB])


def lane_seen(
    coverage: Coverage, X_WB: RigidTransform, agent: AgentClass, fallback_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per approach: metres of lane the sensors vouch for with the rover at X_WB, and how long
    from a phantom's front entering the onboard view to its track (caution's detection_delay_s;
    ``fallback_s``: the rover's slowest channel's)."""
    onboard, each = coverage.monitor.channel_visible_lengths_from(X_WB, agent.height_m)
    phantom, cam = agent.phantom, coverage.camera_coverage_m
    seen = np.array(
        [
            lane_vouched_m(
                float(v),
                cam[j] if j < len(cam) else None,
                coverage.camera_age_s,
                coverage.camera_confirmation_s,
                phantom,
            )
            for j, v in enumerate(onboard)
        ]
    )
    ch = coverage.channel_detection_s
    t_d = [detection_delay_s(float(v), each[j], ch, phantom, fallback_s) for j, v in enumerate(onboard)]
    return seen, np.asarray(t_d)


def profile(
    policy: str,
    agent: AgentClass,
    path,
    conflict_s: list[float],
    z_WB: float,
    coverage: Coverage,
    rover: RoverLimits,
    margin_m: float,
    step_m: float = 0.1,
    s_range: tuple[float, float] | None = None,
) -> Profile:
    """v*(s) along ``path`` (body arc lengths in ``s_range``, default from 0 to the rear past
    the last conflict point) for one agent class."""
    s0, s1 = s_range or (0.0, max(conflict_s) + rover.half_length_m)
    # The grid, and the last position from which each lane can still be stopped short of (room
    # 0: where v* is least, exactly), with the margin and without (the physical limit).
    edges = [c - rover.half_length_m - agent.half_width_m - g - 1e-6 for c in conflict_s for g in {margin_m, 0.0}]
    s = np.unique(np.concatenate([np.arange(s0, s1 + 1e-9, step_m), [e for e in edges if s0 <= e <= s1]]))
    xy = path.points_at(s)
    phantom = agent.phantom
    n, m = len(s), len(conflict_s)
    out = Profile(
        policy, agent, s, xy, np.full(n, np.nan), np.full(n, math.inf), [""] * n, np.zeros((n, m)), np.zeros((n, m))
    )
    out.detection_s = np.full((n, m), rover.detection_s)
    for k in range(n):
        seen, t_d = lane_seen(coverage, body_pose(path, s[k], z_WB), agent, rover.detection_s)
        out.seen_m[k] = seen[:m]
        if coverage.channel_detection_s:
            out.detection_s[k] = t_d[:m]
    out.v_star, out.through_from, out.binding, out.room_m = _limits_along(
        s, out.seen_m, out.detection_s, conflict_s, rover, phantom, margin_m
    )
    return out


def _limits_along(s, seen_m, detection_s, conflict_s, rover, phantom, margin_m):
    n = len(s)
    speeds = np.arange(0.0, MAX_SPEED_MPS + 1e-9, SPEED_STEP_MPS)
    v_star, through, binding, room = np.full(n, np.nan), np.full(n, math.inf), [""] * n, np.zeros(seen_m.shape)
    for k in range(n):
        D = np.asarray(conflict_s) - (s[k] + rover.half_length_m)
        seen, t_d = seen_m[k], detection_s[k]
        moving = limits_at(D, seen, speeds[-1], rover, phantom, margin_m, t_d)
        room[k] = [lim.room_m for lim in moving]
        if all(lim.binding in ("committed", "past") for lim in moving):
            binding[k] = "past" if all(lim.binding == "past" for lim in moving) else "committed"
            continue
        rows = [limits_at(D, seen, float(v), rover, phantom, margin_m, t_d) for v in speeds]
        v_star[k], through[k] = speed_limit(rows, speeds)
        binding[k] = _binding(rows[min(int(round(v_star[k] / SPEED_STEP_MPS)) + 1, len(rows) - 1)])
    return v_star, through, binding, room


def lane_needed_to_go(D: float, rover: RoverLimits, phantom: Phantom) -> float:
    """Lane (m) the sensors must vouch for so that the rover, standing ``D`` before a conflict
    point, gets its rear through before a phantom from beyond it could reach its side."""
    clear = D - phantom.half_width_m + 2 * rover.half_length_m + 2 * phantom.half_width_m + CLEAR_EXTRA_M
    return phantom.speed_mps * time_to_drive(clear, 0.0, rover) + rover.half_width_m


def _binding(row: list[CautionLimit]) -> str:
    """What limits the speed just above v*: the approach whose stop-short limit is lowest."""
    stops = [(lim.speed_mps, k) for k, lim in enumerate(row) if lim.binding == "stop short"]
    return f"stop short of approach {min(stops)[1]}" if stops else "none"
