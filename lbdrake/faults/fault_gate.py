"""FaultGate: one fault on a producer's output port, where it enters the diagram.

Input ``in``, output ``out`` (the same message type: an abstract value, e.g. a LidarScan or an
ObstacleList, or a vector with its capture stamp at ``stamp_index``) and ``stamp`` (the capture
stamp of what ``out`` hands on, for the logs). In each window [start, end) the gate hands on:

  HOLD       the last message published before the window, again, its old stamp; ``transform``,
             if given, is applied to it once (``empty_scan``: a blackout that keeps the stamp)
  EVERY_NTH  only every ``every``-th new message (new: its key, by default its stamp, differs);
             between them the last one passed
  MAP        ``transform(message)`` for each message stamped inside the window, pure (a bias,
             extra noise, no fix); a message stamped before the window passes as it is

and outside every window the input as it is, except that a message published inside a window is
never handed on, also not after it (HOLD and EVERY_NTH keep what they held until a newer one).

Drake caches outputs, so ``out`` depends only on the input, the time and the gate's state. The
state is updated by a per-step event, which sees the input as it was before anything published
at that instant: at the first step in a window the input is the last message from before it,
at the first step after a window the last one published inside it. A message not yet seen by
that event (published at this very step) is judged by the output itself from the state.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import EventStatus, LeafSystem

HOLD, EVERY_NTH, MAP = "hold", "every_nth", "map"
MODES = (HOLD, EVERY_NTH, MAP)


@dc.dataclass(frozen=True)
class _GateState:
    window: int = -1  # the window the state refers to (-1: none yet)
    held: object = None  # HOLD: the (transformed) message captured; EVERY_NTH: the last passed
    key: object = None  # EVERY_NTH: the newest message counted; after a window: the last one in it
    count: int = 0  # EVERY_NTH: new messages counted in the window
    released: bool = False  # the first step after the window has been seen

    def __deepcopy__(self, memo):
        return self  # immutable (its messages are never mutated either)


def empty_scan(scan):
    """A LidarScan with no points that keeps the scan's stamp, sensor and timing."""
    z = np.zeros(0, np.float32)
    return dc.replace(
        scan, xyz=np.zeros((0, 3), np.float32), intensity=z, ring=np.zeros(0, np.uint16), time=z, range=z, truth_range=z
    )


class FaultGate(LeafSystem):
    """``model``: a model message (abstract ports) or an int (vector ports of that size, stamp at
    ``stamp_index``). ``windows``: [(start, end), ...] in time order, not overlapping."""

    def __init__(
        self,
        model,
        windows,
        mode: str = HOLD,
        transform=None,
        every: int = 1,
        key=None,
        stamp_index: int = 0,
        name: str = "fault_gate",
    ):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"FaultGate mode: one of {MODES}, got {mode!r}")
        self.set_name(name)
        self._windows, self._mode, self._transform, self._every = tuple(windows), mode, transform, int(every)
        self._vector = isinstance(model, int)
        if self._vector:
            self._stamp_of = lambda v: float(v[stamp_index])
            self._in = self.DeclareVectorInputPort("in", model)
            self.DeclareVectorOutputPort("out", model, lambda c, o: o.SetFromVector(self._current(c)))
        else:
            self._stamp_of = _message_stamp
            self._in = self.DeclareAbstractInputPort("in", AbstractValue.Make(model))
            self.DeclareAbstractOutputPort(
                "out", lambda: AbstractValue.Make(model), lambda c, o: o.set_value(self._current(c))
            )
        self._key = key or self._stamp_of
        self.DeclareVectorOutputPort("stamp", 1, lambda c, o: o.SetFromVector([self._stamp_of(self._current(c))]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_GateState()))
        if mode != MAP:
            self.DeclarePerStepUnrestrictedUpdateEvent(self._step)

    @property
    def windows(self) -> tuple:
        return self._windows

    def _window_at(self, t: float) -> int:
        for i, (a, b) in enumerate(self._windows):
            if a <= t < b:
                return i
        return -1

    def _input(self, context):
        v = self._in.Eval(context)
        return np.array(v) if self._vector else v

    def _current(self, context):
        m = self._input(context)
        if self._mode == MAP:
            return self._transform(m) if self._window_at(self._stamp_of(m)) >= 0 else m
        s: _GateState = context.get_abstract_state(self._state).get_value()
        w = self._window_at(context.get_time())
        if w < 0 or s.window != w:
            # Outside a window, or in one no step has seen yet: the input, unless it is still the
            # message published inside the window before (what was held is held until a newer one).
            return s.held if self._carried(s, m) else m
        if self._mode == HOLD or self._key(m) == s.key:
            return s.held
        return m if (s.count + 1) % self._every == 0 else s.held

    def _carried(self, s: _GateState, m) -> bool:
        """Whether the input is (still) a message published inside the last window."""
        return s.window >= 0 and (not s.released or self._key(m) == s.key)

    def _step(self, context, state):
        s: _GateState = context.get_abstract_state(self._state).get_value()
        m = self._input(context)
        w = self._window_at(context.get_time())
        if w >= 0 and s.window != w and self._carried(s, m):
            # No step between two windows: the new one goes on holding what the last one held.
            new = _GateState(window=w, held=s.held, key=self._key(m))
        elif w >= 0 and s.window != w:
            held = self._transform(m) if self._transform is not None else m
            new = _GateState(window=w, held=held, key=self._key(m))
        elif w >= 0 and self._mode == EVERY_NTH and self._key(m) != s.key:
            count = s.count + 1
            new = dc.replace(s, key=self._key(m), count=count, held=m if count % self._every == 0 else s.held)
        elif w < 0 and s.window >= 0 and not s.released:
            new = dc.replace(s, key=self._key(m), released=True)
        else:
            return EventStatus.DidNothing()
        state.get_mutable_abstract_state(self._state).set_value(new)
        return EventStatus.Succeeded()


def _message_stamp(m) -> float:
    """A message's capture stamp: its own, or the newest of its obstacles' (-inf for none)."""
    stamp = getattr(m, "stamp", None)
    if stamp is not None:
        return float(stamp)
    return max((float(o.stamp) for o in m), default=-math.inf)
