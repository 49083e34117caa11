"""Fault injection: a scenario's timeline of sensor and link faults (faults.py)."""
