"""The infrastructure-to-vehicle link: message rate, latency and jitter, packet loss
(independent, and bursty with a two-state Gilbert-Elliott channel), reordering.

Every ``1 / rate_hz`` the sender packs the newest camera tracks into a message that keeps their
capture time. A message is lost with the channel's current loss probability; otherwise it arrives
after ``latency_s`` plus a uniform jitter in [0, ``jitter_s``], so with jitter longer than the send
interval messages overtake each other. The receiver keeps the newest message by capture time and
ignores older ones that arrive late (counted). All randomness from the scenario seed.

Faults (lbdrake/faults/timeline.py): during an ``outage`` window every message sent is lost
(counted as lost); during a ``freeze`` window the receiver keeps the message it had, whatever
arrives (the data's age grows: stale data).
"""

import dataclasses as dc

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lbdrake.errors import ScenarioError
from lbdrake.faults.timeline import active
from lbdrake.messages import ObstacleList

MAX_RATE_HZ = 100.0
MAX_DELAY_S = 10.0


@dc.dataclass
class V2iConfig:
    rate_hz: float = 10.0
    latency_s: float = 0.1
    jitter_s: float = 0.0
    # Independent loss probability (the Gilbert-Elliott channel's good state).
    loss: float = 0.0
    # Bursts: probability per message of entering / leaving the bad state, and its loss.
    burst_enter: float = 0.0
    burst_leave: float = 0.5
    burst_loss: float = 1.0

    def validate(self, prefix: str) -> None:
        if not 0 < self.rate_hz <= MAX_RATE_HZ:
            raise ScenarioError(
                f"field '{prefix}.rate_hz': must be in (0, {MAX_RATE_HZ:g}] Hz (V2X messages "
                f"come at 1-100 Hz; SAE J2735 basic safety messages at 10 Hz), got {self.rate_hz}"
            )
        # Written as `not (0 <= v <= max)`: NaN and infinity fail too.
        for name in ("latency_s", "jitter_s"):
            v = getattr(self, name)
            if not 0 <= v <= MAX_DELAY_S:
                raise ScenarioError(
                    f"field '{prefix}.{name}': must be in [0, {MAX_DELAY_S:g}] s (older data is "
                    f"of no use to a controller with a few seconds' horizon), got {v}"
                )
        for name in ("loss", "burst_enter", "burst_leave", "burst_loss"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ScenarioError(f"field '{prefix}.{name}': a probability in [0, 1], got {v}")


@dc.dataclass(frozen=True)
class _LinkState:
    in_flight: tuple = ()  # ((arrival time, capture time, ObstacleList), ...)
    received: ObstacleList = ObstacleList()
    received_capture: float = -np.inf
    bad: bool = False
    sent: int = 0
    delivered: int = 0
    lost: int = 0
    stale_arrivals: int = 0

    def __deepcopy__(self, memo):
        return self


# The ``stats`` output: messages sent, delivered, lost, arrived out of date (overtaken by a newer
# one), and the age of the newest received data (s since its capture; inf before any).
V2iStats = namedview("V2iStats", ["sent", "delivered", "lost", "stale_arrivals", "data_age_s"])


class V2iLink(LeafSystem):
    """Input ``tracks`` (ObstacleList, sender side). Outputs ``received`` (the newest delivered
    message's ObstacleList) and ``stats`` (``V2iStats``)."""

    def __init__(self, config: V2iConfig, seed: int, name: str = "v2i_link", outages=(), freezes=()):
        super().__init__()
        self.set_name(name)
        self._config = config
        self._outages, self._freezes = tuple(outages), tuple(freezes)
        self._seed = int(seed)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(ObstacleList()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_LinkState()))
        # Sends at the message rate; deliveries are checked on a fine tick so latency is honoured.
        self._tick = min(0.005, 0.5 / config.rate_hz)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / config.rate_hz, 0.0, self._send)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._tick, 0.0, self._deliver)
        self.DeclareAbstractOutputPort(
            "received",
            lambda: AbstractValue.Make(ObstacleList()),
            lambda c, o: o.set_value(c.get_abstract_state(self._state).get_value().received),
            prerequisites_of_calc={self.xa_ticket()},
        )
        self.DeclareVectorOutputPort(
            "stats",
            len(V2iStats.get_fields()),
            self._calc_stats,
            prerequisites_of_calc={self.xa_ticket(), self.time_ticket()},
        )

    def _send(self, context, state):
        slot = state.get_mutable_abstract_state(self._state)
        s: _LinkState = slot.get_value()
        cfg = self._config
        tracks = self._tracks.Eval(context)
        n = s.sent
        rng = np.random.default_rng([self._seed, 271828, n])
        u_state, u_loss, u_jit = rng.random(3)
        bad = s.bad
        bad = (u_state < cfg.burst_enter) if not bad else not (u_state < cfg.burst_leave)
        p_loss = cfg.burst_loss if bad else cfg.loss
        t = context.get_time()
        # How old what is sent is: the list's own capture time (an empty list too), else its
        # newest track's; an empty list without a stamp carries no data at all (the camera has
        # not produced a frame: before its first, or held there by a fault).
        capture = tracks.stamp if tracks.stamp is not None else max((o.stamp for o in tracks), default=-np.inf)
        if u_loss < p_loss or active(self._outages, t):
            slot.set_value(dc.replace(s, bad=bad, sent=n + 1, lost=s.lost + 1))
            return
        arrival = t + cfg.latency_s + cfg.jitter_s * u_jit
        slot.set_value(dc.replace(s, bad=bad, sent=n + 1, in_flight=s.in_flight + ((arrival, capture, tracks),)))

    def _deliver(self, context, state):
        slot = state.get_mutable_abstract_state(self._state)
        s: _LinkState = slot.get_value()
        t = context.get_time()
        due = [m for m in s.in_flight if m[0] <= t + 1e-9]
        if not due:
            return
        rest = tuple(m for m in s.in_flight if m[0] > t + 1e-9)
        received, capture, stale = s.received, s.received_capture, s.stale_arrivals
        frozen = active(self._freezes, t)
        for _, cap, tracks in sorted(due, key=lambda m: m[0]):
            if frozen:
                continue  # the receiver hands on what it had
            if cap > capture:
                received, capture = tracks, cap
            elif cap > -np.inf:
                stale += 1  # overtaken by a newer message: older data is ignored
            # (a message carrying no data at all, sent before the camera's first frame, is neither)
        slot.set_value(
            dc.replace(
                s,
                in_flight=rest,
                received=received,
                received_capture=capture,
                delivered=s.delivered + len(due),
                stale_arrivals=stale,
            )
        )

    def _calc_stats(self, context, output):
        s: _LinkState = context.get_abstract_state(self._state).get_value()
        stats = V2iStats(np.zeros(len(V2iStats.get_fields())))
        stats.sent, stats.delivered, stats.lost, stats.stale_arrivals = s.sent, s.delivered, s.lost, s.stale_arrivals
        stats.data_age_s = context.get_time() - s.received_capture
        output.SetFromVector(stats[:])
