"""A GNSS receiver: position fixes with noise, and zones where reception degrades or fails.

Zones are axis-aligned rectangles in the world frame (``[x_min, y_min, x_max, y_max]``):
``outage`` gives no fix (inside an underground car park), ``multipath`` adds a bias and inflates
the noise (between buildings, seed 002 §5.4). Outside every zone a fix has the configured noise.
"""

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError


@dc.dataclass
class GnssZone:
    name: str = "car_park"
    box: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 1.0, 1.0])
    mode: str = "outage"  # "outage" or "multipath"
    bias_m: list[float] = dc.field(default_factory=lambda: [0.0, 0.0, 0.0])
    sigma_scale: float = 1.0

    def contains(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.box
        return x0 <= x <= x1 and y0 <= y <= y1


@dc.dataclass
class GnssConfig:
    enabled: bool = False
    rate_hz: float = 5.0
    # 1-sigma noise (m): horizontal per axis and vertical. DGNSS-class receiver.
    sigma_horizontal_m: float = 0.3
    sigma_vertical_m: float = 0.5
    zones: list[GnssZone] = dc.field(default_factory=list)

    def validate(self, prefix: str) -> None:
        if not 1.0 <= self.rate_hz <= 10.0:
            raise ScenarioError(f"field '{prefix}.rate_hz': GNSS fixes come at 1-10 Hz, got {self.rate_hz}")
        # Written as `not (v > 0)`: NaN fails too.
        for name in ("sigma_horizontal_m", "sigma_vertical_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ScenarioError(f"field '{prefix}.{name}': noise sigmas must be > 0, got {v!r}")
        for i, z in enumerate(self.zones):
            p = f"{prefix}.zones[{i}]"
            if len(z.box) != 4 or not all(map(math.isfinite, z.box)):
                raise ScenarioError(f"field '{p}.box': expected [x_min, y_min, x_max, y_max]")
            if not (z.box[2] > z.box[0] and z.box[3] > z.box[1]):
                raise ScenarioError(f"field '{p}.box': zone '{z.name}' has no area ({z.box})")
            if z.mode not in ("outage", "multipath"):
                raise ScenarioError(f"field '{p}.mode': 'outage' or 'multipath', got '{z.mode}'")
            if len(z.bias_m) != 3 or not all(map(math.isfinite, z.bias_m)):
                raise ScenarioError(f"field '{p}.bias_m': needs [x, y, z] (finite), got {z.bias_m}")
            if not (math.isfinite(z.sigma_scale) and z.sigma_scale > 0):
                raise ScenarioError(f"field '{p}.sigma_scale': must be > 0, got {z.sigma_scale!r}")


class Gnss(LeafSystem):
    """Input ``body_poses`` (the plant's). Output ``fix`` [x, y, z, valid, sigma_h, sigma_v,
    stamp] for the antenna at the body origin, held between fixes."""

    def __init__(self, config: GnssConfig, body_index: int, seed: int, name: str = "gnss"):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._body = int(body_index)
        self._seed = int(seed)
        self._poses = self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self._xd = self.DeclareDiscreteState(np.array([0, 0, 0, 0, 1, 1, -1.0, 0.0]))
        self.DeclarePeriodicDiscreteUpdateEvent(1.0 / config.rate_hz, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        self.DeclareVectorOutputPort(
            "fix",
            7,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._xd).value()[:7]),
            prerequisites_of_calc={self.xd_ticket()},
        )

    def zone_at(self, x: float, y: float):
        for z in self._config.zones:
            if z.contains(x, y):
                return z
        return None

    def _update(self, context, discrete_state):
        cfg = self._config
        x = context.get_discrete_state(self._xd).get_value()
        n = int(x[7])
        p = self._poses.Eval(context)[self._body].translation()
        zone = self.zone_at(p[0], p[1])
        sig = np.array([cfg.sigma_horizontal_m] * 2 + [cfg.sigma_vertical_m])
        rng = np.random.default_rng([self._seed, 104729, n])
        noise = rng.standard_normal(3)
        valid = 1.0
        fix = p.copy()
        if zone is not None and zone.mode == "outage":
            valid = 0.0
        else:
            if zone is not None:
                sig = sig * zone.sigma_scale
                fix = fix + np.asarray(zone.bias_m)
            fix = fix + sig * noise
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            [*fix, valid, sig[0], sig[2], context.get_time(), n + 1]
        )
