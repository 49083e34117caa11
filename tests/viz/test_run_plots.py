"""A run's plots.png (lbdrake/viz/run_plots.py): written by every run, its panels, and the events
it marks taken from the run's own outcome and logged series."""

import numpy as np
import pytest

from conftest import SCENARIOS
from lbdrake.scenario import load_scenario
from lbdrake.sim.outcome import STANDSTILL_SPEED, RunLog
from lbdrake.sim.runner import simulate, write_outputs
from lbdrake.viz.run_plots import run_events

FILE = SCENARIOS / "blind_corner.yaml"
ORACLE = ["perception_source: oracle", "localization: ground_truth"]


@pytest.fixture(scope="module")
def connected_run():
    s = load_scenario(FILE, "condition_3", ["policy: connected", *ORACLE, "simulation.duration_s: 2.0"])
    return simulate(s, name="condition_3")


def test_every_run_writes_plots_png(connected_run, tmp_path):
    import matplotlib.image

    paths = write_outputs(connected_run, tmp_path)
    assert paths["plots"] == tmp_path / "plots.png"
    image = matplotlib.image.imread(paths["plots"])
    # Speed, gaps, mode and brake, time to conflict, V2I data age (connected; no estimator here).
    assert image.shape[0] > 5 * 150 and image.shape[1] > 600


def test_the_events_are_the_runs_own(connected_run):
    o, series = connected_run.outcome, connected_run.series
    events = run_events(o, series)
    labels = dict((label, t) for t, label in events)
    assert [t for t, _ in events] == sorted(t for t, _ in events)
    assert labels["brake onset"] == o.brake_onset_s
    assert labels["rc_car observable"] == o.agents[0]["first_observable_s"]
    # The stop: the first logged sample at rest after the brake onset, the one before still moving.
    log = RunLog.of(series)
    k = int(np.searchsorted(log.t, labels["stop"]))
    assert log.t[k] == labels["stop"] and log.speed[k] < STANDSTILL_SPEED <= log.speed[k - 1]
    assert o.stopped and labels["brake onset"] < labels["stop"]
    assert not any(label.startswith("collision") for label in labels)


def test_a_collision_is_an_event_at_the_runs_end():
    s = load_scenario(FILE, "condition_3", ["policy: onboard", *ORACLE])
    r = simulate(s, name="condition_3")
    events = run_events(r.outcome, r.series)
    assert r.outcome.collision and events[-1] == (r.outcome.sim_time_s, "collision with rc_car")
    assert "stop" not in [label for _, label in events]
