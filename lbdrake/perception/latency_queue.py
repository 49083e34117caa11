"""A processing pipeline's latency: every input's result is released at its own capture time plus
the processing latency (or when it was produced, if that is later: an input can wait for the
processor's next tick), in capture order. None is dropped unless the queue has a maximum length;
then an input that finds the queue full is dropped (the processor is busy) and counted.

Dropping the incoming input rather than the oldest waiting one is deliberate: with the oldest
dropped, a queue shorter than latency / input period would replace every result before its
release and deliver nothing at all (a lidar faster than its processing, a single pending slot).

The queue is an immutable value, so that it can live in a Drake abstract state: ``push`` and
``advance`` return new queues; ``output(t)`` is the newest result released by time t."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.containers import namedview

from lbdrake.errors import ScenarioError

# Diagnostics port of a block with a latency queue: results waiting, released, dropped so far.
QueueStats = namedview("QueueStats", ["pending", "released", "dropped"])

# Release times within this of the clock count as reached (periodic ticks are sums of floats).
_TIME_EPS = 1e-9


@dc.dataclass(frozen=True)
class LatencyQueue:
    latency_s: float = 0.0
    max_length: int = 0  # results waiting at most; 0: unbounded
    pending: tuple = ()  # ((release time, result), ...) in release order
    newest: object = None  # the newest released result (None before the first)
    released: int = 0
    dropped: int = 0

    def __post_init__(self):
        if self.latency_s < 0 or self.max_length < 0:
            raise ScenarioError(
                f"latency queue: latency ({self.latency_s}) and maximum length ({self.max_length}) must be >= 0"
            )

    def push(self, result, capture_s: float, produced_s: float) -> LatencyQueue:
        """Queues ``result`` of an input captured at ``capture_s`` and processed at ``produced_s``;
        released at max(capture + latency, produced), never before a result queued earlier."""
        if self.max_length and len(self.pending) >= self.max_length:
            return dc.replace(self, dropped=self.dropped + 1)
        release = max(capture_s + self.latency_s, produced_s)
        if self.pending:
            release = max(release, self.pending[-1][0])
        return dc.replace(self, pending=self.pending + ((release, result),))

    def due(self, t: float) -> int:
        """How many of the waiting results are released by time t."""
        return sum(1 for release, _ in self.pending if release <= t + _TIME_EPS)

    def advance(self, t: float) -> LatencyQueue:
        """The queue at time t: every result due by then released, the newest kept."""
        k = self.due(t)
        if k == 0:
            return self
        return dc.replace(self, pending=self.pending[k:], newest=self.pending[k - 1][1], released=self.released + k)

    def output(self, t: float, default=None):
        """The newest result released by time t (``default`` before the first)."""
        k = self.due(t)
        if k:
            return self.pending[k - 1][1]
        return self.newest if self.newest is not None else default

    def next_release_s(self) -> float:
        return self.pending[0][0] if self.pending else math.inf

    def stats(self, t: float) -> QueueStats:
        k = self.due(t)
        return QueueStats(np.array([len(self.pending) - k, self.released + k, self.dropped], float))

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's value copies may share it
