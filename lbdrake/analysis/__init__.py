"""Analyses computed from the configs alone, without a simulation: what the sensors can observe
at a blind corner and whether the rover can then stop short or clear (feasibility.py)."""
