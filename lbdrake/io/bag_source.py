"""BagSource: a recording played into a Drake diagram on lbdrake's own port types, so that the
blocks that read live sensors (deskew, scan matcher, EKF) read the recording unchanged.

A periodic discrete update every ``tick_s`` (default: the IMU's median sample period) releases
every message whose time has come: an IMU sample or GNSS fix at its stamp, a scan at its end
(stamp + scan period), as a live sensor publishes it. Between releases each output holds the
newest message, as the simulated sensors' outputs do; before the first, the sensors' own
"nothing yet" values (stamp -1)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError
from lbdrake.io.bag_reader import NO_FIX, Recording
from lbdrake.messages import LidarScan
from lbdrake.sensors.imu import G

NO_IMU = (0.0, 0.0, G, 0.0, 0.0, 0.0, -1.0)


@dc.dataclass
class BagSourceConfig:
    # Release period (s); 0: the IMU's median sample period, so that every sample is released
    # at the EKF's step as the simulated IMU's are.
    tick_s: float = 0.0
    # A message counts as due up to this much after its stamp's tick (the clock's rounding).
    tolerance_s: float = 1e-6

    def validate(self, prefix: str) -> None:
        if not (math.isfinite(self.tick_s) and 0.0 <= self.tick_s <= 1.0):
            raise ScenarioError(f"field '{prefix}.tick_s': in [0, 1] s (0: the IMU period), got {self.tick_s!r}")
        if not (math.isfinite(self.tolerance_s) and 0.0 <= self.tolerance_s <= 1e-3):
            raise ScenarioError(f"field '{prefix}.tolerance_s': in [0, 1e-3] s, got {self.tolerance_s!r}")


class BagSource(LeafSystem):
    """Outputs ``scan`` (LidarScan, sensor frame, stamp = scan start), ``imu`` [f (3), w (3),
    stamp] and ``gnss`` [x, y, z, valid, sigma_h, sigma_v, stamp] (the layouts of ``Imu`` and
    ``Gnss``) and ``released`` [scans, IMU samples, GNSS fixes released so far]."""

    def __init__(self, recording: Recording, config: BagSourceConfig = BagSourceConfig(), name: str = "bag_source"):
        super().__init__()
        self.set_name(name)
        self._rec = recording
        self._tick = config.tick_s or recording.imu_period_s
        self._tol = config.tolerance_s
        self._scans = recording.scans
        self._due = (
            np.array([s.stamp + recording.scan_period_s for s in recording.scans]),
            recording.imu[:, 6],
            recording.gnss[:, 6],
        )
        self._xd = self.DeclareDiscreteState(np.zeros(3))
        self.DeclarePeriodicDiscreteUpdateEvent(self._tick, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)
        deps = {self.xd_ticket()}
        self.DeclareAbstractOutputPort(
            "scan", lambda: AbstractValue.Make(LidarScan.empty("lidar")), self._calc_scan, prerequisites_of_calc=deps
        )
        self.DeclareVectorOutputPort("imu", 7, self._calc_imu, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("gnss", 7, self._calc_gnss, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort(
            "released", 3, lambda c, o: o.SetFromVector(self._count(c)), prerequisites_of_calc=deps
        )

    @property
    def tick_s(self) -> float:
        return self._tick

    def _count(self, context) -> np.ndarray:
        return context.get_discrete_state(self._xd).get_value()

    def _update(self, context, discrete_state):
        t = context.get_time() + self._tol
        discrete_state.get_mutable_vector(self._xd).SetFromVector(
            [np.searchsorted(due, t, side="right") for due in self._due]
        )

    def _calc_scan(self, context, output):
        n = int(self._count(context)[0])
        output.set_value(self._scans[n - 1] if n else LidarScan.empty("lidar"))

    def _calc_imu(self, context, output):
        n = int(self._count(context)[1])
        output.SetFromVector(self._rec.imu[n - 1] if n else NO_IMU)

    def _calc_gnss(self, context, output):
        n = int(self._count(context)[2])
        output.SetFromVector(self._rec.gnss[n - 1] if n else NO_FIX)
