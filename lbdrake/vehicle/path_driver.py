"""A driver for vehicles that follow their own path at a set speed (the RC car).

It knows nothing of the rover: seed 003's RC car is driven through the junction at a steady
speed whatever happens there."""


import dataclasses as dc
import math

from pydrake.systems.framework import LeafSystem

from lbdrake.control.path import Path, pure_pursuit_steer


@dc.dataclass
class PathDriverConfig:
    speed_mps: float = 2.975
    lookahead_m: float = 0.6
    speed_gain_per_s: float = 3.0
    rate_hz: float = 100.0


class PathDriver(LeafSystem):
    """Input ``state`` [x, y, yaw, vx, vy, yaw_rate]; output ``command`` [accel, steer], held
    between updates at ``rate_hz``."""

    def __init__(self, path: Path, config: PathDriverConfig, wheelbase_m: float,
                 max_accel_mps2: float, name: str = "agent"):
        super().__init__()
        self.set_name(f"{name}_driver")
        self._path = path
        self._config = config
        self._wheelbase = wheelbase_m
        self._max_accel = max_accel_mps2
        self._state = self.DeclareVectorInputPort("state", 6)
        self._command = self.DeclareDiscreteState(2)
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareStateOutputPort("command", self._command)

    def _update(self, context, discrete_state):
        x, y, yaw, vx, vy, _ = self._state.Eval(context)
        u = math.cos(yaw) * vx + math.sin(yaw) * vy
        accel = self._config.speed_gain_per_s * (self._config.speed_mps - u)
        accel = min(max(accel, -self._max_accel), self._max_accel)
        steer = pure_pursuit_steer(x, y, yaw, self._path, self._config.lookahead_m, self._wheelbase)
        discrete_state.get_mutable_vector(self._command).SetFromVector([accel, steer])
