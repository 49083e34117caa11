"""A scenario's fault timeline: ``faults: [{target, kind, start_s, end_s}]``.

Each fault acts on one producer for a time window [start_s, end_s) (end_s left out: to the end of
the run). Which kinds each target takes:

  v2i       outage (nothing is delivered: every message sent in the window is lost),
            freeze (the receiver keeps handing on the last message from before the window,
            with its old capture time: stale data, which its age shows)

The consumers are not told: they must notice from the data itself (its age, its silence).
"""


import dataclasses as dc
import math

from lbdrake.errors import ScenarioError

# end_s when none is given: longer than any run (every scenario number is finite).
UNTIL_THE_END_S = 1e9

KINDS = {
    "v2i": ("outage", "freeze"),
}


@dc.dataclass
class FaultConfig:
    target: str = "v2i"
    kind: str = "outage"
    start_s: float = 0.0
    end_s: float = UNTIL_THE_END_S

    def validate(self, prefix: str) -> None:
        if self.target not in KINDS:
            raise ScenarioError(f"field '{prefix}.target': one of {', '.join(KINDS)}, got '{self.target}'")
        if self.kind not in KINDS[self.target]:
            raise ScenarioError(f"field '{prefix}.kind': a {self.target} fault is one of "
                                f"{', '.join(KINDS[self.target])}, got '{self.kind}'")
        if not (math.isfinite(self.start_s) and self.start_s >= 0):
            raise ScenarioError(f"field '{prefix}.start_s': a time >= 0 s, got {self.start_s}")
        if not self.end_s > self.start_s:        # NaN fails too
            raise ScenarioError(f"field '{prefix}.end_s': must be after start_s ({self.start_s} s), got {self.end_s}")


def windows(faults, target: str, kind: str) -> tuple[tuple[float, float], ...]:
    """The [start, end) windows of the faults of one target and kind, in time order."""
    return tuple(sorted((f.start_s, f.end_s) for f in faults if f.target == target and f.kind == kind))


def active(wins, t: float) -> bool:
    return any(a <= t < b for a, b in wins)
