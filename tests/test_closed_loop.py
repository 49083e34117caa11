"""Whole blind-corner scenarios in closed loop on the oracle reference perception (ground truth
filtered by what the sensors could see): seed 003's outcomes as the upper bound of perception.
The sensor-perception runs are in test_connected.py and test_lidar_perception.py."""

import json
import subprocess
import sys

import pytest

from conftest import DIAGRAMS, REPO
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate
from lbdrake.vehicle.vehicle_forces import stopping_distance

FILE = DIAGRAMS / "blind_corner.yaml"


ORACLE = "perception_source: oracle"


def _run(name, *overrides):
    return simulate(load_scenario(FILE, name, [ORACLE, *overrides]), name=name).outcome


def test_onboard_condition_3_collides_with_the_hidden_rc_car():
    o = _run("condition_3", "policy: onboard")
    assert o.collision and o.collision_with == "rc_car"
    assert o.collision_speed_mps > 2.0                   # side impact by the 3 m/s RC car
    assert o.threat_first_observable_s is None           # the lidar never saw it (seed 003 §3.1.2)


@pytest.mark.parametrize("name", ["condition_1", "condition_2"])
def test_onboard_conditions_1_2_are_near_misses_then_stop_at_the_far_wall(name):
    o = _run(name, "policy: onboard")
    assert not o.collision and o.stopped
    assert o.brake_cause == "far_wall"
    assert o.stop_gap_m == pytest.approx(0.6, abs=0.05)   # the controller's stop margin
    assert o.min_gap_m < 1.0


@pytest.mark.parametrize("name", ["condition_1", "condition_2", "condition_3"])
def test_connected_stops_without_collision(name):
    o = _run(name, "policy: connected")
    assert not o.collision and o.stopped
    assert o.threat_first_observable_s is not None and o.threat_first_observable_s < 0.1


def test_connected_condition_3_brakes_for_the_rc_car_within_a_few_tenths():
    o = _run("condition_3", "policy: connected")
    s = load_scenario(FILE, "condition_3", [ORACLE, "policy: connected"])
    assert o.brake_cause == "rc_car"
    # Camera frame + processing + the link's message period + V2I latency + one control period, at most.
    bound = (1 / 30 + s.oracle.camera_processing_s + 1 / s.v2i.rate_hz + s.v2i.latency_s
             + 1 / s.controller.rate_hz + 1e-6)
    assert 0 < o.response_time_s <= bound
    # It was already slowing when it braked, so it stops within the full-brake distance.
    a = min(s.ego.dynamics.max_decel_mps2, 9.81 * s.friction_mu)
    v = o.ego_speed_at_brake_mps
    assert v ** 2 / (2 * a) < o.braking_distance_m <= stopping_distance(v, s.ego.dynamics, s.friction_mu)


@pytest.mark.parametrize("policy", ["onboard", "connected"])
def test_fast_dynamics_keep_the_outcome(policy):
    # make sweep runs the plant and the actuators at 4 ms: the outcome, the gap and the impact
    # speed must be those of the 1 ms default.
    ref = _run("condition_3", f"policy: {policy}", "localization: ground_truth")
    fast = _run("condition_3", f"policy: {policy}", "localization: ground_truth",
                "simulation.plant_time_step_s: 0.004")
    assert (fast.collision, fast.stopped, fast.end_reason) == (ref.collision, ref.stopped, ref.end_reason)
    assert fast.min_gap_m == pytest.approx(ref.min_gap_m, abs=0.02)
    if ref.collision:
        assert fast.collision_speed_mps == pytest.approx(ref.collision_speed_mps, abs=0.1)
    else:
        assert fast.brake_onset_s == pytest.approx(ref.brake_onset_s, abs=0.02)


def test_oracle_reference_on_ground_truth_simulates_no_lidar():
    from lbdrake.builder import build
    s = load_scenario(FILE, "condition_3", [ORACLE, "localization: ground_truth"])
    assert build(s).lidars == []                     # nothing reads it: not simulated
    s = load_scenario(FILE, "condition_3", [ORACLE, "localization: ground_truth",
                                             "simulation.always_simulate_lidar: true"])
    assert len(build(s).lidars) == len(s.ego.lidars)


def test_same_scenario_and_seed_give_the_same_outcome():
    a, b = _run("condition_1", "policy: connected"), _run("condition_1", "policy: connected")
    strip = lambda o: {k: v for k, v in o.to_json().items() if k not in ("wall_time_s", "real_time_factor")}
    assert strip(a) == strip(b)


def test_cli_run_writes_summary_series_and_replay(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "lbdrake.cli", "run", str(FILE), "--scenario", "condition_3",
                           "--set", "policy: onboard", "--set", ORACLE, "--out", str(tmp_path)],
                          capture_output=True, text=True, cwd=REPO, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "COLLISION with rc_car" in proc.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in ("collision", "collision_speed_mps", "stopped", "min_gap_m", "response_time_s",
                "braking_distance_m", "sim_time_s", "wall_time_s", "seed"):
        assert key in summary
    assert summary["collision"] is True and summary["seed"] == 3
    assert (tmp_path / "timeseries.npz").stat().st_size > 0
    html = (tmp_path / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) > 100_000
