"""FaultGate through its ports: a producer publishes a message stamped with its publication time
every 0.1 s (at 0.0, 0.1, ...); the gate between it and its readers blacks it out, freezes it,
passes every n-th or maps it in a window, and passes everything else unchanged."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from lbdrake.faults.fault_gate import EVERY_NTH, HOLD, MAP, FaultGate, empty_scan
from lbdrake.messages import LidarScan

PERIOD = 0.1


def _scan(stamp: float) -> LidarScan:
    one = np.ones(1, np.float32)
    return LidarScan(
        sensor="ticker",
        stamp=stamp,
        xyz=np.ones((1, 3), np.float32),
        intensity=one,
        ring=np.zeros(1, np.uint16),
        time=0 * one,
        range=one,
    )


class _Ticker(LeafSystem):
    """Publishes a one-point scan (``scan``) and [stamp, value] (``sample``) every PERIOD s."""

    def __init__(self):
        super().__init__()
        self._s = self.DeclareAbstractState(AbstractValue.Make(_scan(-1.0)))
        self._x = self.DeclareDiscreteState(np.array([-1.0, 0.0]))
        self.DeclarePeriodicUnrestrictedUpdateEvent(PERIOD, 0.0, self._publish)
        self.DeclareAbstractOutputPort(
            "scan",
            lambda: AbstractValue.Make(_scan(-1.0)),
            lambda c, o: o.set_value(c.get_abstract_state(self._s).get_value()),
        )
        self.DeclareVectorOutputPort("sample", 2, lambda c, o: o.SetFromVector(c.get_discrete_state(self._x).value()))

    def _publish(self, context, state):
        t = context.get_time()
        state.get_mutable_abstract_state(self._s).set_value(_scan(t))
        state.get_mutable_discrete_state(self._x).SetFromVector([t, 10.0 * t])


# Drake handles the updates due at t at the start of the next step: the gate is read just after.
JUST_AFTER = 1e-6


def _run(gate_args, times, vector=False):
    """(stamp, number of points or value) of what the gate hands on just after each of ``times``."""
    builder = DiagramBuilder()
    ticker = builder.AddSystem(_Ticker())
    gate = builder.AddSystem(FaultGate(2 if vector else _scan(-1.0), **gate_args))
    builder.Connect(ticker.GetOutputPort("sample" if vector else "scan"), gate.GetInputPort("in"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    out = []
    for t in times:
        sim.AdvanceTo(t + JUST_AFTER)
        ctx = gate.GetMyContextFromRoot(sim.get_context())
        m = gate.GetOutputPort("out").Eval(ctx)
        stamp = gate.GetOutputPort("stamp").Eval(ctx)[0]
        out.append((round(float(stamp), 6), round(float(m[1]), 6) if vector else len(m)))
    return out


def test_outside_every_window_the_gate_passes_the_input_as_it_is():
    got = _run(dict(windows=[(5.0, 6.0)], mode=HOLD), [0.0, 0.05, 0.1, 0.35, 1.0])
    assert got == [(0.0, 1), (0.0, 1), (0.1, 1), (0.3, 1), (1.0, 1)]


def test_freeze_hands_on_the_last_message_from_before_the_window_with_its_old_stamp():
    # Window [0.3, 0.6): the message published at 0.3 is the first one held back.
    got = _run(dict(windows=[(0.3, 0.6)], mode=HOLD), [0.29, 0.3, 0.45, 0.59, 0.6, 0.7])
    assert got == [(0.2, 1), (0.2, 1), (0.2, 1), (0.2, 1), (0.6, 1), (0.7, 1)]


def test_a_message_published_inside_the_window_is_never_handed_on():
    # Window [0.3, 0.65): the one published at 0.6 is inside; after the end the old one stays
    # until the first message published after it (0.7).
    got = _run(dict(windows=[(0.3, 0.65)], mode=HOLD), [0.6, 0.65, 0.69, 0.7])
    assert got == [(0.2, 1), (0.2, 1), (0.2, 1), (0.7, 1)]


def test_blackout_hands_on_the_old_message_emptied_keeping_its_stamp():
    got = _run(dict(windows=[(0.3, 0.6)], mode=HOLD, transform=empty_scan), [0.2, 0.3, 0.5, 0.6])
    assert got == [(0.2, 1), (0.2, 0), (0.2, 0), (0.6, 1)]


def test_a_blackout_from_the_start_never_hands_on_anything_new():
    got = _run(dict(windows=[(0.0, 0.25)], mode=HOLD, transform=empty_scan), [0.0, 0.1, 0.2, 0.3])
    assert got == [(-1.0, 0), (-1.0, 0), (-1.0, 0), (0.3, 1)]


def test_degraded_rate_passes_every_nth_new_message_and_holds_the_last_one_passed_between():
    # Window [0.25, 1.25): ten messages (0.3 ... 1.2); the 3rd, 6th and 9th pass.
    times = [0.2, 0.3, 0.4, 0.5, 0.7, 0.8, 1.1, 1.2, 1.25, 1.3]
    got = [s for s, _ in _run(dict(windows=[(0.25, 1.25)], mode=EVERY_NTH, every=3), times)]
    assert got == [0.2, 0.2, 0.2, 0.5, 0.5, 0.8, 1.1, 1.1, 1.1, 1.3]


def test_two_windows_each_hold_what_came_before_them():
    got = _run(dict(windows=[(0.2, 0.4), (0.6, 0.8)], mode=HOLD), [0.3, 0.5, 0.7, 0.8])
    assert got == [(0.1, 1), (0.5, 1), (0.5, 1), (0.8, 1)]


def test_a_vector_blackout_holds_the_last_sample_and_its_stamp():
    got = _run(dict(windows=[(0.3, 0.6)], mode=HOLD), [0.2, 0.4, 0.6], vector=True)
    assert got == [(0.2, 2.0), (0.2, 2.0), (0.6, 6.0)]


def test_map_transforms_exactly_the_samples_stamped_inside_the_window():
    plus_100 = lambda v: v + np.array([0.0, 100.0])
    got = _run(dict(windows=[(0.3, 0.6)], mode=MAP, transform=plus_100), [0.2, 0.3, 0.5, 0.6], vector=True)
    # The stamp stays; the value at 0.3 and 0.5 is mapped, at 0.2 and 0.6 not.
    assert got == [(0.2, 2.0), (0.3, 103.0), (0.5, 105.0), (0.6, 6.0)]


def test_an_unknown_mode_is_refused():
    with pytest.raises(ValueError, match="mode"):
        FaultGate(2, [(0.0, 1.0)], mode="sometimes")
