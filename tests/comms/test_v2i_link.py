"""The V2I link through its ports, in a Simulator: latency, capture times, loss (independent and
bursty), the seeded loss pattern, jitter and reordering; and the scenario's link fields."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from conftest import SCENARIOS
from lbdrake.comms.v2i_link import V2iConfig, V2iLink, V2iStats
from lbdrake.messages import Obstacle, ObstacleList
from lbdrake.scenario import ScenarioError, load_scenario

FILE = SCENARIOS / "blind_corner.yaml"


class _Tracks(LeafSystem):
    """Camera tracks captured `ages` s before now (one track per age; none for an empty list);
    ``list_age``: the list itself stamped that long before now (None: unstamped)."""

    def __init__(self, ages=(0.0,), list_age=None):
        super().__init__()
        self._ages = tuple(ages)
        self._list_age = list_age
        self.DeclareAbstractOutputPort("tracks", lambda: AbstractValue.Make(ObstacleList()), self._calc)

    def _calc(self, context, output):
        t = context.get_time()
        output.set_value(
            ObstacleList(
                tuple(
                    Obstacle(
                        id=k, name="", source="camera", stamp=t - age, p_W=(0, 0), yaw=0.0, half_extents=(0.2, 0.1)
                    )
                    for k, age in enumerate(self._ages)
                ),
                stamp=None if self._list_age is None else t - self._list_age,
            )
        )


def _link(config, t_end, seed=0, ages=(0.0,), list_age=None, **faults):
    """(times, V2iStats of fields x samples) after every simulator step."""
    builder = DiagramBuilder()
    link = builder.AddSystem(V2iLink(config, seed, **faults))
    src = builder.AddSystem(_Tracks(ages, list_age))
    builder.Connect(src.get_output_port(), link.GetInputPort("tracks"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    rows = []

    def watch(root):
        rows.append((root.get_time(), *link.GetOutputPort("stats").Eval(link.GetMyContextFromRoot(root))))
        return EventStatus.Succeeded()

    sim.set_monitor(watch)
    sim.AdvanceTo(t_end)
    rows = np.array(rows)
    return rows[:, 0], V2iStats(rows[:, 1:].T)


def test_link_delays_messages_by_its_latency():
    t, stats = _link(V2iConfig(rate_hz=10, latency_s=0.3), 2.0)
    # Capture stamps are the send times (no capture stamp newer than now): age is latency .. +1/rate.
    age = stats.data_age_s
    settled = t > 0.5
    assert age[settled].min() >= 0.3 - 1e-6 and age[settled].max() <= 0.3 + 0.1 + 0.006
    assert np.isinf(age[t < 0.29]).all()  # nothing has arrived yet


def test_data_age_counts_from_the_tracks_capture_not_from_the_send():
    # Tracks captured 0.25 s and 0.5 s before each send: the message carries the newer capture
    # time, so the data is latency + 0.25 s old on arrival, up to one message period more.
    latency, period = 0.1, 0.1
    t, stats = _link(V2iConfig(rate_hz=1 / period, latency_s=latency), 2.0, ages=(0.5, 0.25))
    age = stats.data_age_s[t > 0.5]
    assert age.min() == pytest.approx(latency + 0.25, abs=1e-6)
    assert age.max() <= latency + 0.25 + period + 0.006
    # No tracks and no stamp on the list: no data at all (no camera frame yet), however many
    # such messages arrive.
    t, stats = _link(V2iConfig(rate_hz=1 / period, latency_s=latency), 2.0, ages=())
    assert np.isinf(stats.data_age_s).all() and stats.delivered[-1] > 10
    assert stats.stale_arrivals[-1] == 0  # no data is not old data
    # An empty list stamped with its frame's capture time (the camera detector's, the oracle's)
    # carries that age: a camera frozen on an empty frame shows as old data, not fresh.
    t, stats = _link(V2iConfig(rate_hz=1 / period, latency_s=latency), 2.0, ages=(), list_age=0.4)
    age = stats.data_age_s[t > 0.6]
    assert age.min() == pytest.approx(latency + 0.4, abs=1e-6) and age.max() <= latency + 0.4 + period + 0.006


def test_link_loses_the_configured_fraction_independent_and_in_bursts():
    _, stats = _link(V2iConfig(rate_hz=50, latency_s=0.0, loss=0.3), 40.0)
    sent, lost = stats.sent[-1], stats.lost[-1]
    assert lost / sent == pytest.approx(0.3, abs=0.03)
    # Gilbert-Elliott: bursts of mean length 1 / burst_leave, lost at 100 %.
    t, stats = _link(V2iConfig(rate_hz=50, latency_s=0.0, burst_enter=0.05, burst_leave=0.25), 40.0)
    sent, lost = stats.sent[-1], stats.lost[-1]
    p_bad = 0.05 / (0.05 + 0.25)
    assert lost / sent == pytest.approx(p_bad, abs=0.05)
    # Longest stretch without data is far longer than independent loss of the same rate gives.
    age = stats.data_age_s
    assert age[np.isfinite(age)].max() > 0.2


def _loss_pattern(seed):
    """Which of the messages sent in 10 s at 50 Hz with 30 % loss were lost, in order."""
    _, stats = _link(V2iConfig(rate_hz=50, latency_s=0.0, loss=0.3), 10.0, seed=seed)
    sent = np.concatenate([[0], stats.sent.astype(int)])  # from before the first send
    lost = np.concatenate([[0], stats.lost.astype(int)])
    # At each send, whether the lost count went up with it.
    pattern = np.zeros(sent[-1], bool)
    for k in np.flatnonzero(np.diff(sent) > 0) + 1:
        pattern[sent[k] - 1] = lost[k] > lost[k - 1]
    return pattern


def test_the_loss_pattern_is_a_function_of_the_seed():
    a, b, other = _loss_pattern(3), _loss_pattern(3), _loss_pattern(4)
    assert len(a) == len(b) == len(other) >= 500
    np.testing.assert_array_equal(a, b)
    # Another seed: another pattern (two independent 30 % patterns agree on 58 % of messages).
    assert np.mean(a == other) == pytest.approx(0.3**2 + 0.7**2, abs=0.08)


def _stale_fraction(period, jitter):
    """Probability that a message is overtaken: some later message, sent m periods after it,
    draws a jitter lower by more than m periods (uniform jitter in [0, jitter])."""
    u = np.linspace(0.0, 1.0, 20001)
    on_time = np.ones_like(u)
    for m in range(1, math.ceil(jitter / period)):
        on_time *= 1.0 - np.clip(u - m * period / jitter, 0.0, 1.0)
    return 1.0 - np.trapezoid(on_time, u)


def test_jitter_reorders_messages_and_old_ones_are_ignored():
    rate, jitter, t_end = 20, 0.2, 10.0
    t, stats = _link(V2iConfig(rate_hz=rate, latency_s=0.05, jitter_s=jitter), t_end)
    stale = stats.stale_arrivals[-1]
    assert stale > 10  # overtaken messages arrived and were dropped
    # As many as the jitter model gives (binomial spread, 4 sigma).
    n = stats.delivered[-1]
    p = _stale_fraction(1 / rate, jitter)
    assert stale == pytest.approx(n * p, abs=4 * math.sqrt(n * p * (1 - p)))
    assert stats.lost[-1] == 0
    age = stats.data_age_s
    capture = (t - age)[np.isfinite(age)]
    assert np.all(np.diff(capture) >= -1e-9)  # the received data never goes back in time


@pytest.mark.parametrize(
    "override,field",
    [
        ("v2i.latency_s: -0.1", "v2i.latency_s"),
        ("v2i.loss: 1.5", "v2i.loss"),
        ("v2i.burst_enter: -0.2", "v2i.burst_enter"),
    ],
)
def test_bad_link_values_name_the_field(override, field):
    with pytest.raises(ScenarioError, match=f"blind_corner.yaml: scenario 'condition_3'.*{field}"):
        load_scenario(FILE, "condition_3", [override])


@pytest.mark.parametrize("kind", ["outages", "freezes"])
def test_an_outage_or_a_freeze_lets_the_data_age_grow_for_its_window(kind):
    # 10 Hz, 0.1 s latency: the data is 0.1-0.2 s old, except in the window [1, 2) s, during
    # which nothing new is handed on: its age grows by 1 s per s, then recovers after the first
    # message sent (outage) or arriving (freeze) after the window.
    cfg = V2iConfig(rate_hz=10, latency_s=0.1)
    t, stats = _link(cfg, 3.0, **{kind: ((1.0, 2.0),)})
    age = stats.data_age_s
    normal = (t > 0.3) & (t < 1.0) | (t > 2.3)
    assert age[normal].max() <= 0.2 + 0.006
    at = lambda s: age[np.searchsorted(t, s)]
    # The newest capture handed on: an outage still delivers the message sent at 0.9 s (it
    # arrives at 1.0 s); a freeze from 1.0 s holds the one that arrived at 0.9 s (sent at 0.8 s).
    last_before = 0.9 if kind == "outages" else 0.8
    assert at(1.95) == pytest.approx(1.95 - last_before, abs=0.01)
    lost = stats.lost[-1]
    assert lost == (10 if kind == "outages" else 0)  # the messages sent at 1.0 .. 1.9 s
