"""A driver for vehicles that follow their own path with a speed profile (the RC car, a
pedestrian, a car).

It knows nothing of the rover: seed 003's RC car is driven through the junction at a steady
speed whatever happens there. Profiles: ``constant`` (at speed from the start), ``from_rest``
(standing at the start, accelerating at the vehicle's limit to speed), ``stop_and_go`` (at
speed, stopping at ``stop_at_s_m`` along its path for ``stop_duration_s``, then on)."""

import dataclasses as dc
import math

from pydrake.systems.framework import LeafSystem

from lbdrake.control.path import Path, pure_pursuit_steer

PROFILES = ("constant", "from_rest", "stop_and_go")


@dc.dataclass
class SpeedProfile:
    kind: str = "constant"
    # stop_and_go: where the vehicle's body origin stops (arc length along its path, m) and how long.
    stop_at_s_m: float = 0.0
    stop_duration_s: float = 1.0

    def validate(self, prefix: str) -> None:
        from lbdrake.errors import ScenarioError

        if self.kind not in PROFILES:
            raise ScenarioError(
                f"field '{prefix}.kind': unknown speed profile '{self.kind}' (one of {', '.join(PROFILES)})"
            )
        if not (math.isfinite(self.stop_duration_s) and self.stop_duration_s >= 0):
            raise ScenarioError(f"field '{prefix}.stop_duration_s': must be >= 0, got {self.stop_duration_s!r}")
        if not math.isfinite(self.stop_at_s_m):
            raise ScenarioError(f"field '{prefix}.stop_at_s_m': must be a finite arc length")

    @property
    def starts_at_rest(self) -> bool:
        return self.kind == "from_rest"


@dc.dataclass
class PathDriverConfig:
    speed_mps: float = 2.975
    profile: SpeedProfile = dc.field(default_factory=SpeedProfile)
    lookahead_m: float = 0.6
    speed_gain_per_s: float = 3.0
    rate_hz: float = 100.0


class PathDriver(LeafSystem):
    """Input ``state`` [x, y, yaw, vx, vy, yaw_rate]; output ``command`` [accel, steer], held
    between updates at ``rate_hz``."""

    def __init__(
        self, path: Path, config: PathDriverConfig, wheelbase_m: float, max_accel_mps2: float, name: str = "agent"
    ):
        super().__init__()
        self.set_name(f"{name}_driver")
        self._path = path
        self._config = config
        self._wheelbase = wheelbase_m
        self._max_accel = max_accel_mps2
        self._state = self.DeclareVectorInputPort("state", 6)
        # [accel, steer, time the stop began (-inf: not yet; +inf: done)]
        self._command = self.DeclareDiscreteState([0.0, 0.0, -math.inf])
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort(
            "command",
            2,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._command).get_value()[:2]),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def target_speed(self, t: float, s: float, u: float, stop_began: float) -> tuple[float, float]:
        """(target speed, when the stop began) for the profile, at time t, arc length s, speed u."""
        cfg, profile = self._config, self._config.profile
        if profile.kind != "stop_and_go" or stop_began == math.inf:
            return cfg.speed_mps, stop_began
        if stop_began == -math.inf:
            # Brake to stop at stop_at_s_m: v^2 = 2 a d.
            d = profile.stop_at_s_m - s
            if d <= 0.0 and u < 0.05:
                return 0.0, t
            v_allowed = math.sqrt(2.0 * self._max_accel * max(d, 0.0))
            return min(cfg.speed_mps, v_allowed), stop_began
        if t - stop_began >= profile.stop_duration_s:
            return cfg.speed_mps, math.inf
        return 0.0, stop_began

    def _update(self, context, discrete_state):
        x, y, yaw, vx, vy, _ = self._state.Eval(context)
        u = math.cos(yaw) * vx + math.sin(yaw) * vy
        stop_began = context.get_discrete_state(self._command).get_value()[2]
        s, _ = self._path.project((x, y))
        target, stop_began = self.target_speed(context.get_time(), s, u, stop_began)
        accel = self._config.speed_gain_per_s * (target - u)
        accel = min(max(accel, -self._max_accel), self._max_accel)
        steer = pure_pursuit_steer(x, y, yaw, self._path, self._config.lookahead_m, self._wheelbase)
        discrete_state.get_mutable_vector(self._command).SetFromVector([accel, steer, stop_began])
