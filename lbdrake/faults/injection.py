"""Where the scenario's faults enter the diagram: ``FaultInjector`` puts a ``FaultGate`` (one per
fault, in the scenario's order) on a producer's output port, between the producer and everything
that reads it, and only for the targets that have faults, so a fault-free diagram is unchanged.

The build stages call it where each producer's output enters the diagram (the lidar's scan, the
stereo points, the pole camera's tracks, the IMU's samples, the GNSS fixes, the scan matcher's
measurement); the V2I link applies its own faults and only reports here. The gate of the last
fault on each target is logged (``fault_<target>``: its ``stamp`` output, or for the IMU and GNSS
the vector the consumer receives), for the outcome to tell when the data showed the fault.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from lbdrake.errors import ScenarioError
from lbdrake.faults.fault_gate import EVERY_NTH, HOLD, MAP, FaultGate, empty_scan
from lbdrake.sensors.imu import G

# A GNSS fix: [x, y, z, valid, sigma_h, sigma_v, stamp]; an IMU sample: [f (3), w (3), stamp]; a
# scan-pose measurement: [stamp, accepted, pose (6)].
GNSS_VALID, _GNSS_STAMP = 3, 6
_IMU_STAMP = 6
_SCAN_POSE_STAMP = 0
# The IMU's and GNSS's gates are logged as the vector their reader gets, the others' as their
# ``stamp`` output: where each logged ``fault_<target>`` series has the capture stamp.
LOGGED_VECTOR_TARGETS = ("imu", "gnss")
LOGGED_STAMP_ROW = {
    "lidar": 0,
    "stereo": 0,
    "pole_camera": 0,
    "scan_matcher": 0,
    "imu": _IMU_STAMP,
    "gnss": _GNSS_STAMP,
}

# What each target needs in the scenario, for the message naming a fault that nothing receives.
NEEDS = {
    "v2i": "a connected policy",
    "pole_camera": "a connected policy",
    "lidar": "a simulated lidar (perception_source: sensors or an EKF localization)",
    "stereo": "perception_source: sensors with ego.stereo.enabled",
    "imu": "localization: ekf or ekf_passive",
    "scan_matcher": "localization: ekf or ekf_passive",
    "gnss": "an EKF localization with gnss.enabled",
}


@dc.dataclass
class FaultInjector:
    faults: tuple = ()
    seed: int = 0
    logged: dict = dc.field(default_factory=dict)  # series name -> port
    placed: set = dc.field(default_factory=set)  # targets something receives

    def has(self, target: str) -> bool:
        return any(f.target == target for f in self.faults)

    def of(self, target: str) -> list:
        return [f for f in self.faults if f.target == target]

    def report(self, target: str) -> None:
        """A target whose faults a block applies itself (the link)."""
        self.placed.add(target)

    def check_all_placed(self) -> None:
        """Every fault acts on something: a fault on a producer the scenario lacks is an error."""
        for i, f in enumerate(self.faults):
            if f.target not in self.placed:
                raise ScenarioError(
                    f"field 'faults[{i}].target': nothing in this scenario receives "
                    f"'{f.target}' (it needs {NEEDS[f.target]})"
                )

    # -- the producers ---------------------------------------------------------------------------

    def lidar_scan(self, builder, port, model):
        """The first lidar's scan (LidarScan): blackout, freeze, degraded_rate."""
        return self._gates(builder, "lidar", port, model, lambda f: _scan_gate(f))

    def stereo_points(self, builder, port, model):
        """The stereo camera's points (LidarScan layout): blackout, freeze."""
        return self._gates(builder, "stereo", port, model, lambda f: _scan_gate(f))

    def pole_camera_tracks(self, builder, port, model):
        """The pole camera's tracks (ObstacleList) on their way to the link: blackout, freeze."""
        key = lambda tracks: (tracks.stamp, tuple((o.id, o.stamp) for o in tracks))  # an empty list too
        return self._gates(builder, "pole_camera", port, model, lambda f: dict(mode=HOLD, key=key))

    def scan_pose(self, builder, port):
        """The scan matcher's measurement [stamp, accepted, pose (6)] to the EKF: blackout."""
        return self._gates(builder, "scan_matcher", port, 8, lambda f: dict(mode=HOLD, stamp_index=_SCAN_POSE_STAMP))

    def gnss_fix(self, builder, port):
        """The GNSS fix [x, y, z, valid, sigma_h, sigma_v, stamp] to the EKF: blackout."""
        return self._gates(
            builder, "gnss", port, 7, lambda f: dict(mode=MAP, transform=_no_fix, stamp_index=_GNSS_STAMP)
        )

    def imu_sample(self, builder, port, imu_cfg, white_sigma):
        """The IMU's sample [f (3), w (3), stamp] to the EKF: bias_step, noise_burst, blackout.
        ``white_sigma``: the IMU's white-noise sigma per sample (6), ``imu_cfg`` its config."""
        limit = np.array([imu_cfg.accel_range_g * G] * 3 + [math.radians(imu_cfg.gyro_range_dps)] * 3)

        def gate(f):
            if f.kind == "blackout":
                return dict(mode=HOLD, stamp_index=_IMU_STAMP)
            if f.kind == "bias_step":
                return dict(mode=MAP, transform=_Bias(np.asarray(f.bias, float), limit), stamp_index=_IMU_STAMP)
            extra = np.asarray(white_sigma, float) * math.sqrt(f.factor**2 - 1.0)
            return dict(
                mode=MAP, transform=_ExtraNoise(extra, limit, imu_cfg.rate_hz, self.seed), stamp_index=_IMU_STAMP
            )

        return self._gates(builder, "imu", port, 7, gate)

    # -- helpers -----------------------------------------------------------------------------------

    def _gates(self, builder, target: str, port, model, gate_args):
        """The port through one gate per fault of ``target``, in order; the last one logged."""
        self.placed.add(target)
        gates = []
        for f in self.of(target):
            name = f"fault_{target}_{len(gates)}_{f.kind}"
            gate = builder.AddSystem(FaultGate(model, [(f.start_s, f.end_s)], name=name, **gate_args(f)))
            builder.Connect(port, gate.GetInputPort("in"))
            port = gate.GetOutputPort("out")
            gates.append(gate)
        if gates:
            logged = port if target in LOGGED_VECTOR_TARGETS else gates[-1].GetOutputPort("stamp")
            self.logged[f"fault_{target}"] = logged
        return port


def _scan_gate(f) -> dict:
    if f.kind == "blackout":
        return dict(mode=HOLD, transform=empty_scan)
    if f.kind == "freeze":
        return dict(mode=HOLD)
    return dict(mode=EVERY_NTH, every=int(f.factor))


def _no_fix(fix: np.ndarray) -> np.ndarray:
    """A fix without a position (as a receiver reports one in an outage), its stamp kept."""
    out = np.zeros_like(fix)
    out[GNSS_VALID + 1 :] = fix[GNSS_VALID + 1 :]
    return out


@dc.dataclass(frozen=True)
class _Bias:
    bias: np.ndarray
    limit: np.ndarray

    def __call__(self, sample: np.ndarray) -> np.ndarray:
        out = sample.copy()
        out[:6] = np.clip(sample[:6] + self.bias, -self.limit, self.limit)
        return out


@dc.dataclass(frozen=True)
class _ExtraNoise:
    """Independent white noise per sample, drawn from the seed and the sample's index (its stamp
    times the rate), so that the same sample always gets the same noise."""

    sigma: np.ndarray
    limit: np.ndarray
    rate_hz: float
    seed: int

    def __call__(self, sample: np.ndarray) -> np.ndarray:
        n = int(round(sample[_IMU_STAMP] * self.rate_hz))
        out = sample.copy()
        noise = self.sigma * np.random.default_rng([self.seed, 0xFA17, n]).standard_normal(6)
        out[:6] = np.clip(sample[:6] + noise, -self.limit, self.limit)
        return out
