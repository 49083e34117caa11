"""The latency queue of a processing pipeline: each input's result released at its own capture
time + latency (or when produced, if later), in order, none dropped unless a maximum length is
set; then the inputs that find it full are dropped and counted."""

import math

import pytest

from lbdrake.errors import ScenarioError
from lbdrake.perception.latency_queue import LatencyQueue, QueueStats


def _fed(period, latency, n, max_length=0, advance=True):
    """A queue fed n inputs captured (and processed) every ``period`` s, advanced to each input's
    time before it is pushed (as a periodic processor does), unless ``advance`` is False."""
    q = LatencyQueue(latency, max_length)
    for k in range(n):
        q = (q.advance(k * period) if advance else q).push(k, capture_s=k * period, produced_s=k * period)
    return q


@pytest.mark.parametrize("period", [0.2, 0.1, 0.05])  # 5, 10, 20 Hz
@pytest.mark.parametrize("latency_periods", [0.5, 2.5])  # latency below and above the period
def test_every_input_is_released_at_its_capture_time_plus_the_latency_in_order(period, latency_periods):
    latency, n = latency_periods * period, 8
    # At each release time exactly that input becomes the newest; a moment before, the one before.
    q = _fed(period, latency, n, advance=False)
    for k in range(n):
        release = k * period + latency
        assert q.output(release) == k
        assert q.output(release - 1e-6) == (k - 1 if k else None)
    # Fed and advanced as a processor ticking every period/7 does: all n released, in order.
    q, seen, t, k = LatencyQueue(latency), [], 0.0, 0
    while t <= n * period + latency:
        q = q.advance(t)
        while k < n and k * period <= t + 1e-12:
            q = q.push(k, capture_s=k * period, produced_s=t)
            k += 1
        if q.newest is not None and (not seen or seen[-1] != q.newest):
            seen.append(q.newest)
        t += period / 7
    assert seen == list(range(n))
    assert QueueStats(q.stats(t)[:]).released == n and q.dropped == 0 and not q.pending


def test_an_input_processed_after_its_latency_is_released_when_processed():
    # Captured at 0, processed at 0.3 s (it waited for the processor): with a 0.1 s latency it
    # cannot come out before 0.3 s; one captured at 0.35, processed at once, comes at 0.45.
    q = LatencyQueue(0.1).push("late", capture_s=0.0, produced_s=0.3)
    assert q.output(0.299) is None and q.output(0.3) == "late"
    q = q.push("next", capture_s=0.35, produced_s=0.35)
    assert q.output(0.449) == "late" and q.output(0.45) == "next"


def test_results_keep_their_order_when_an_earlier_one_is_released_later():
    # The first waited for processing until 0.5 s; the second, captured later and due at 0.3 s,
    # must not overtake it: it comes out with it, the newest of the two.
    q = LatencyQueue(0.1).push("a", 0.0, 0.5).push("b", 0.2, 0.2)
    assert q.output(0.45) is None
    assert q.output(0.5) == "b" and q.advance(0.5).released == 2


@pytest.mark.parametrize("latency_periods", [2.5, 4.0])
def test_a_full_queue_drops_the_new_inputs_and_counts_them(latency_periods):
    # Length 1, latency L = m periods: an input is taken only when the one before has been
    # released, i.e. every ceil(m)-th input; the others are dropped and counted.
    period, n = 0.1, 12
    latency = latency_periods * period
    q = _fed(period, latency, n, max_length=1)
    q = q.advance(n * period + latency)
    every = math.ceil(latency_periods - 1e-9)
    taken = list(range(0, n, every))
    assert q.newest == taken[-1]
    assert q.released == len(taken) and q.dropped == n - len(taken)
    stats = QueueStats(q.stats(n * period + latency)[:])
    assert (stats.pending, stats.released, stats.dropped) == (0, len(taken), n - len(taken))


def test_unbounded_queue_holds_every_input_while_it_waits():
    # Latency 4 periods: four results in flight at any time, none dropped.
    q = _fed(0.05, 0.2, 10)
    assert len(q.pending) == 4 and q.dropped == 0


def test_negative_latency_or_length_is_refused():
    with pytest.raises(ScenarioError):
        LatencyQueue(-0.1)
    with pytest.raises(ScenarioError):
        LatencyQueue(0.1, -1)
