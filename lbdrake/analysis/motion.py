"""How the rover and an agent move, for the feasibility analysis: the rover along +x at y = 0 at
constant speed (until it reacts), an agent along its own path with its speed profile, and the
points of an agent's body that a sensor may see.

An agent's arc length over time comes from its ``PathDriver`` (the profile's target speed, the
same code the simulation runs) and the actuator of ``VehicleForces`` (command clipped to the
drive / brake and friction limits, dead time, first-order lag), integrated at 1 ms: the
longitudinal dynamics of the simulation without the rest of it. A constant profile is exact:
s = s0 + v t.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from lbdrake.analysis.model_boxes import BodyExtent
from lbdrake.control.path import Path
from lbdrake.vehicle.path_driver import PathDriver, PathDriverConfig, SpeedProfile
from lbdrake.vehicle.vehicle_forces import GRAVITY, VehicleDynamicsConfig, braking_decel

_INTEGRATION_STEP_S = 1e-3
# VehicleForces fades the brake force below this speed (it holds the vehicle, not reverses it).
_BRAKE_HOLD_SPEED = 0.02


@dc.dataclass(frozen=True)
class RoverMotion:
    """The rover on a straight path along +x at y = 0, at constant speed."""

    front_x0_m: float  # its front at t = 0
    speed_mps: float
    extent: BodyExtent

    def front_x(self, t) -> np.ndarray:
        return self.front_x0_m + self.speed_mps * np.asarray(t, float)

    def body_x(self, t) -> np.ndarray:
        return self.front_x(t) - self.extent.front_m

    def time_front_at(self, x: float) -> float:
        """When its front reaches x (0 if it already has; inf if it never does)."""
        ahead = x - self.front_x0_m
        if ahead <= 0.0:
            return 0.0
        return ahead / self.speed_mps if self.speed_mps > 0.0 else math.inf

    def time_rear_at(self, x: float) -> float:
        return self.time_front_at(x + self.extent.length_m)


@dc.dataclass(frozen=True)
class AgentMotion:
    """An agent on its path: arc length of its body origin ``s_body`` at times ``t`` (beyond the
    last sample it goes on at its last speed)."""

    name: str
    path: Path
    extent: BodyExtent
    t: np.ndarray
    s_body: np.ndarray

    @property
    def final_speed_mps(self) -> float:
        return float((self.s_body[-1] - self.s_body[-2]) / (self.t[-1] - self.t[-2]))

    def s_body_at(self, t) -> np.ndarray:
        t = np.asarray(t, float)
        s = np.interp(t, self.t, self.s_body)
        return np.where(t > self.t[-1], self.s_body[-1] + self.final_speed_mps * (t - self.t[-1]), s)

    def time_body_at(self, s: float) -> float:
        """The first time its body origin reaches arc length s (0 if it starts past it)."""
        if s <= self.s_body[0]:
            return 0.0
        k = int(np.searchsorted(self.s_body, s, side="left"))
        if k >= len(self.s_body):
            v = self.final_speed_mps
            return self.t[-1] + (s - self.s_body[-1]) / v if v > 0.0 else math.inf
        s0, s1, t0, t1 = self.s_body[k - 1], self.s_body[k], self.t[k - 1], self.t[k]
        return float(t0 + (t1 - t0) * (s - s0) / (s1 - s0))

    def poses(self, t) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) body origin positions and (N,) headings at times t."""
        s = self.s_body_at(np.atleast_1d(t))
        return self.path.points_at(s), self.path.headings_at(s)

    def outline_B(self, spacing_m: float = 0.02, max_points: int = 160) -> np.ndarray:
        """(K, 2) points on the outline of its footprint in its body frame, corners included."""
        e = self.extent
        x0, x1, y0, y1 = -e.rear_m, e.front_m, e.centre_y_m - e.half_width_m, e.centre_y_m + e.half_width_m
        spacing = max(spacing_m, 2.0 * (x1 - x0 + y1 - y0) / max_points)
        nx, ny = max(1, math.ceil((x1 - x0) / spacing)), max(1, math.ceil((y1 - y0) / spacing))
        xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
        pts = [
            np.column_stack([xs, np.full_like(xs, y0)]),
            np.column_stack([xs, np.full_like(xs, y1)]),
            np.column_stack([np.full(ny - 1, x0), ys[1:-1]]),
            np.column_stack([np.full(ny - 1, x1), ys[1:-1]]),
        ]
        return np.concatenate(pts)

    def body_points(self, t, low_m: float, levels: int = 5, outline_B: np.ndarray | None = None) -> np.ndarray:
        """(N, K, L, 3) world points of its body at times t: the outline's columns at ``levels``
        heights from max(low_m, its bottom) to its top."""
        outline = self.outline_B() if outline_B is None else outline_B
        xy, yaw = self.poses(t)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        wx = xy[:, None, 0] + c * outline[None, :, 0] - s * outline[None, :, 1]
        wy = xy[:, None, 1] + s * outline[None, :, 0] + c * outline[None, :, 1]
        z = np.linspace(max(low_m, self.extent.bottom_m), self.extent.top_m, levels)
        n, k = wx.shape
        return np.stack(
            [
                np.broadcast_to(wx[..., None], (n, k, levels)),
                np.broadcast_to(wy[..., None], (n, k, levels)),
                np.broadcast_to(z, (n, k, levels)),
            ],
            axis=-1,
        )


def agent_arc_lengths(
    path: Path,
    s_body0: float,
    speed_mps: float,
    profile: SpeedProfile,
    dynamics: VehicleDynamicsConfig,
    mu: float,
    t_max: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(t, s_body) of an agent over [0, t_max]: its driver's command through its actuator."""
    if profile.kind == "constant":
        return np.array([0.0, t_max]), np.array([s_body0, s_body0 + speed_mps * t_max])
    driver_cfg = PathDriverConfig(speed_mps=speed_mps, profile=profile)
    driver = PathDriver(path, driver_cfg, dynamics.wheelbase_m, dynamics.max_accel_mps2)
    dt = _INTEGRATION_STEP_S
    steps = int(math.ceil(t_max / dt))
    every = max(1, int(round(1.0 / (driver_cfg.rate_hz * dt))))
    lo, hi = -min(dynamics.max_decel_mps2, mu * GRAVITY), min(dynamics.max_accel_mps2, mu * GRAVITY)
    delay = [0.0] * int(round(dynamics.dead_time_s / dt))
    alpha = 1.0 - math.exp(-dt / dynamics.lag_time_constant_s)
    u = 0.0 if profile.starts_at_rest else speed_mps
    s, applied, command, stop_began = s_body0, 0.0, 0.0, -math.inf
    out = np.empty(steps + 1)
    out[0] = s
    for k in range(steps):
        if k % every == 0:
            target, stop_began = driver.target_speed(k * dt, s, u, stop_began)
            command = min(
                max(driver_cfg.speed_gain_per_s * (target - u), -dynamics.max_accel_mps2), dynamics.max_accel_mps2
            )
        delay.append(min(max(command, lo), hi))
        applied += alpha * (delay.pop(0) - applied)
        accel = applied if applied >= 0.0 else applied * min(u / _BRAKE_HOLD_SPEED, 1.0)
        u = max(u + accel * dt, 0.0)
        s += u * dt
        out[k + 1] = s
    return np.arange(steps + 1) * dt, out


def braking_travel(v: float, since_command_s, dynamics: VehicleDynamicsConfig, mu: float) -> np.ndarray:
    """Distance travelled since a full-brake command at speed v: on at v for the dead time t_d,
    then the deceleration a = min(mu g, a_max) builds up with the lag tau,
    a (1 - exp(-s / tau)), until standstill. At standstill it is ``stopping_distance``
    (v t_d + v tau - a tau^2 / 2 + v^2 / 2a, up to the exponential's tail)."""
    t = np.asarray(since_command_s, float)
    a, tau = braking_decel(dynamics, mu), dynamics.lag_time_constant_s
    s_stop = _braking_stop_time(v, a, tau)

    def travel(s):
        s = np.clip(s, 0.0, s_stop)
        return v * s - a * (s * s / 2 - tau * s + tau * tau * (1.0 - np.exp(-s / tau)))

    return v * np.minimum(t, dynamics.dead_time_s) + travel(t - dynamics.dead_time_s)


def _braking_stop_time(v: float, a: float, tau: float) -> float:
    """Time after the dead time at which v - a (s - tau (1 - exp(-s / tau))) reaches 0 (Newton)."""
    if v <= 0.0:
        return 0.0
    s = v / a + tau
    for _ in range(50):
        f = v - a * (s - tau * (1.0 - math.exp(-s / tau)))
        step = f / (a * (1.0 - math.exp(-s / tau)))
        s += step
        if abs(step) < 1e-12:
            break
    return s
