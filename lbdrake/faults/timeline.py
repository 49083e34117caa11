"""A scenario's fault timeline: ``faults: [{target, kind, start_s, end_s, ...}]``.

Each fault acts on one producer for a time window [start_s, end_s) (end_s left out: to the end of
the run), where the producer's output enters the diagram (lbdrake/faults/injection.py places a
``FaultGate`` there; the link applies its own). Which kinds each target takes:

  v2i           outage (nothing is delivered: every message sent in the window is lost),
                freeze (the receiver keeps handing on the last message from before the window,
                with its old capture time: stale data, which its age shows)
  lidar         blackout (no new scan: the last scan from before the window, emptied, its stamp
                kept: the scan matcher and obstacle detector, which skip a stamp they have seen,
                get nothing new, and nothing old is shown or fused again),
                freeze (the last scan from before the window handed on again, its old stamp),
                degraded_rate (only every ``factor``-th scan passes, an integer >= 2; between
                them the last one passed)
  stereo        blackout (as the lidar's: the stereo points emptied, their old stamp kept),
                freeze (the last stereo points handed on again, old stamp: the lidar-stereo
                fusion does not check their age and fuses them into every new scan)
  pole_camera   blackout, freeze (both: the detector's last tracks from before the window are
                what the link sends, with their old capture times, so the V2I data age grows;
                the detector itself keeps tracking, only its output stops)
  imu           bias_step (``bias`` [ax, ay, az, gx, gy, gz] in m/s^2 and rad/s added to every
                sample taken in the window), noise_burst (the white noise ``factor`` times the
                IMU's: independent noise of sigma sqrt(factor^2 - 1) times the IMU's added,
                then saturated), blackout (the last sample before the window held, old stamp:
                the EKF does not check the IMU's stamp and integrates it again)
  gnss          blackout (every fix taken in the window reports no position, valid 0, as in a
                GNSS outage zone: the EKF skips it)
  scan_matcher  blackout (no new scan-pose measurement reaches the EKF: the last one from
                before the window held, old stamp, which the EKF skips)

A message published in a window is never handed on, also not after it: the consumers get the
first message published at or after end_s. The consumers are not told: they must notice from the
data itself (its age, its silence). The outcome (lbdrake/sim/outcome.py ``fault_records``) says
when the data showed each fault and how.
"""

import dataclasses as dc
import math

from lbdrake.errors import ScenarioError

# end_s when none is given: longer than any run (every scenario number is finite).
UNTIL_THE_END_S = 1e9

KINDS = {
    "v2i": ("outage", "freeze"),
    "lidar": ("blackout", "freeze", "degraded_rate"),
    "stereo": ("blackout", "freeze"),
    "pole_camera": ("blackout", "freeze"),
    "imu": ("bias_step", "noise_burst", "blackout"),
    "gnss": ("blackout",),
    "scan_matcher": ("blackout",),
}
# A noise burst multiplies the noise by at most this; a degraded rate divides the rate by at most this.
MAX_FACTOR = 100.0
# A bias step beyond these is no bias but a broken sensor (the tactical IMU's turn-on biases are
# ~1e-4 m/s^2 and ~4e-6 rad/s; a consumer MEMS after a shock ~0.5 m/s^2, ~0.05 rad/s).
MAX_ACCEL_BIAS_MPS2 = 10.0
MAX_GYRO_BIAS_RADPS = 1.0


@dc.dataclass
class FaultConfig:
    target: str = "v2i"
    kind: str = "outage"
    start_s: float = 0.0
    end_s: float = UNTIL_THE_END_S
    # noise_burst: the noise times factor; degraded_rate: the rate divided by factor (an integer).
    factor: float = 1.0
    # bias_step: [ax, ay, az] m/s^2, [gx, gy, gz] rad/s, added in the IMU frame.
    bias: list[float] = dc.field(default_factory=lambda: [0.0] * 6)

    def validate(self, prefix: str) -> None:
        if self.target not in KINDS:
            raise ScenarioError(f"field '{prefix}.target': one of {', '.join(KINDS)}, got '{self.target}'")
        if self.kind not in KINDS[self.target]:
            raise ScenarioError(
                f"field '{prefix}.kind': a {self.target} fault is one of "
                f"{', '.join(KINDS[self.target])}, got '{self.kind}'"
            )
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ScenarioError(f"field '{prefix}.start_s': a time >= 0 s, got {self.start_s}")
        if not self.end_s > self.start_s:  # NaN fails too
            raise ScenarioError(f"field '{prefix}.end_s': must be after start_s ({self.start_s} s), got {self.end_s}")
        self._validate_factor(prefix)
        self._validate_bias(prefix)

    def _validate_factor(self, prefix: str) -> None:
        f = self.factor
        if self.kind == "noise_burst":
            if not 1.0 < f <= MAX_FACTOR:  # NaN fails too
                raise ScenarioError(
                    f"field '{prefix}.factor': a noise burst multiplies the noise by a "
                    f"factor in (1, {MAX_FACTOR:g}], got {f}"
                )
        elif self.kind == "degraded_rate":
            if not (2 <= f <= MAX_FACTOR and f == int(f)):
                raise ScenarioError(
                    f"field '{prefix}.factor': a degraded rate passes every factor-th "
                    f"message, an integer in [2, {MAX_FACTOR:g}], got {f}"
                )
        elif f != 1.0:
            raise ScenarioError(
                f"field '{prefix}.factor': only a noise_burst or a degraded_rate takes a "
                f"factor (leave it at 1), got {f}"
            )

    def _validate_bias(self, prefix: str) -> None:
        b = self.bias
        if self.kind != "bias_step":
            if len(b) != 6 or any(v != 0.0 for v in b):
                raise ScenarioError(f"field '{prefix}.bias': only a bias_step takes a bias, got {b}")
            return
        if len(b) != 6:
            raise ScenarioError(f"field '{prefix}.bias': [ax, ay, az, gx, gy, gz] (m/s^2, rad/s), got {b}")
        for name, lo, hi, unit in (("accelerometer", 0, 3, "m/s^2"), ("gyro", 3, 6, "rad/s")):
            limit = MAX_ACCEL_BIAS_MPS2 if lo == 0 else MAX_GYRO_BIAS_RADPS
            if not all(abs(v) <= limit for v in b[lo:hi]):  # NaN fails too
                raise ScenarioError(
                    f"field '{prefix}.bias': the {name} bias must be within +-{limit:g} {unit} per axis, got {b[lo:hi]}"
                )
        if not any(b):
            raise ScenarioError(f"field '{prefix}.bias': a bias step of zero changes nothing, got {b}")


def windows(faults, target: str, kind: str) -> tuple[tuple[float, float], ...]:
    """The [start, end) windows of the faults of one target and kind, in time order."""
    return tuple(sorted((f.start_s, f.end_s) for f in faults if f.target == target and f.kind == kind))


def merged(wins) -> tuple[tuple[float, float], ...]:
    """Windows joined where they overlap or touch, in time order."""
    out = []
    for a, b in sorted(wins):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return tuple(out)


def active(wins, t: float) -> bool:
    return any(a <= t < b for a, b in wins)
