"""Fault injection: a scenario's timeline of sensor and link faults (timeline.py), the gate that
applies one on a producer's output port (fault_gate.py) and where the gates go (injection.py)."""
