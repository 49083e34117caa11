"""A run's folder: the resolved scenario it writes reproduces the run exactly; the end rules."""

import json

import numpy as np
import pytest
import yaml

from conftest import SCENARIOS
from lbdrake.cli import main
from lbdrake.control.collision_aware_controller import ControllerStatus, Mode
from lbdrake.scenario import load_scenario
from lbdrake.sim.outcome import STANDSTILL_SPEED
from lbdrake.sim.runner import simulate

SHORT = [
    "perception_source: oracle",
    "localization: ground_truth",
    "policy: connected",
    "simulation.duration_s: 2.0",
    "seed: 11",
]


def test_the_resolved_scenario_of_a_run_reproduces_its_summary_exactly(tmp_path):
    first, again = tmp_path / "first", tmp_path / "again"
    args = ["run", str(SCENARIOS / "blind_corner.yaml"), "--scenario", "condition_3", "--out", str(first)]
    for text in SHORT:
        args += ["--set", text]
    assert main(args) == 0
    for name in ("summary.json", "timing.json", "timeseries.npz", "scenario.yaml", "versions.json"):
        assert (first / name).is_file(), name
    resolved = yaml.safe_load((first / "scenario.yaml").read_text())
    assert list(resolved) == ["condition_3"] and resolved["condition_3"]["seed"] == 11
    versions = json.loads((first / "versions.json").read_text())
    assert versions["drake"] and versions["numpy"] and "lbdrake" in versions
    # Run again from the folder's scenario.yaml alone: the same summary, byte for byte.
    assert main(["run", str(first / "scenario.yaml"), "--scenario", "condition_3", "--out", str(again)]) == 0
    assert (again / "summary.json").read_bytes() == (first / "summary.json").read_bytes()
    summary = json.loads((first / "summary.json").read_text())
    assert "wall_time_s" not in summary and summary["seed"] == 11 and summary["policy"] == "connected"
    assert set(json.loads((first / "timing.json").read_text())) == {"wall_time_s", "real_time_factor"}


def test_a_run_ends_on_a_lasting_stop_for_a_wall_and_not_before():
    # Condition 1 on the oracle: the rover stops for the far wall and stands; the run ends
    # end_after_standstill_s after the hold began (the rover at rest, stopping for something that
    # stays), checked at the controller's rate.
    s = load_scenario(
        SCENARIOS / "blind_corner.yaml",
        "condition_1",
        ["policy: onboard", "perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 12.0"],
    )
    result = simulate(s, name="condition_1")
    o = result.outcome
    assert o.end_reason == "stopped" and o.brake_cause == "far_wall"
    t, x = result.series["ego_state"]
    status = ControllerStatus(result.series["controller_status"][1])
    holding = (np.hypot(x[3], x[4]) < STANDSTILL_SPEED) & (status.mode >= Mode.STOP) & (status.threat_stays > 0.5)
    assert holding[-1]
    broken = np.flatnonzero(~holding)
    hold_start = t[broken[-1] + 1] if len(broken) else t[0]
    period, log_dt = 1.0 / s.controller.rate_hz, 1.0 / s.simulation.log_rate_hz
    assert o.sim_time_s - hold_start == pytest.approx(s.simulation.end_after_standstill_s, abs=period + log_dt)


def test_the_progress_bar_shows_simulated_time_and_the_real_time_factor():
    import io

    from lbdrake.sim.runner import ProgressBar

    class Context:
        def __init__(self, t):
            self.t = t

        def get_time(self):
            return self.t

    out = io.StringIO()
    bar = ProgressBar(2.0, every_s=0.0, file=out)
    seen = []
    watched = bar.watching(lambda c: seen.append(c.t) or "status")
    assert [watched(Context(t)) for t in (0.5, 1.25)] == ["status", "status"]  # the monitor's answer passes
    bar.close()
    assert seen == [0.5, 1.25]
    assert "1.25/2.00 s simulated" in out.getvalue() and "x real time" in out.getvalue()


def test_a_run_without_a_terminal_prints_the_outcome_and_nothing_on_stderr(tmp_path):
    # Quiet by default: no progress bar when stderr is not a terminal, no warning, no Meshcat line.
    import subprocess
    import sys

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "run",
            str(SCENARIOS / "blind_corner.yaml"),
            "--scenario",
            "condition_3",
            "--set",
            "policy: connected",
            "--set",
            "simulation.duration_s: 0.3",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert r.stdout.startswith("scenario condition_3  policy connected")
    assert "simulating" not in r.stdout and "Meshcat" not in r.stdout and "plots.png" in r.stdout
