"""Whole blind-corner scenarios in closed loop on the oracle reference perception (ground truth
filtered by what the sensors could see): seed 003's outcomes as the upper bound of perception.
The sensor-perception runs are in test_connected_policies.py and test_lidar_perception.py."""

import base64
import functools
import json
import math
import re
import subprocess
import sys

import msgpack  # Meshcat's message format (installed with dask[distributed])
import numpy as np
import pytest

from conftest import REPO, SCENARIOS
from lbdrake.builder import build
from lbdrake.control.collision_aware_controller import ControllerStatus
from lbdrake.scenario import load_scenario
from lbdrake.sim.runner import simulate
from lbdrake.vehicle.vehicle_forces import GRAVITY, stopping_distance

FILE = SCENARIOS / "blind_corner.yaml"


ORACLE = "perception_source: oracle"


def _simulate(name, *overrides):
    s = load_scenario(FILE, name, [ORACLE, *overrides])
    return s, simulate(s, name=name)


@functools.cache
def _shared(name, *overrides):
    """``_simulate`` once per module run: the tests that only read the same scenario's result
    (the same file, name and overrides: the same Scenario, seed included) share one simulation."""
    return _simulate(name, *overrides)


@pytest.fixture(scope="module", autouse=True)
def _forget_shared_runs():
    yield
    _shared.cache_clear()  # their diagrams are not kept for the rest of the session


def _run(name, *overrides):
    return _simulate(name, *overrides)[1].outcome


def test_onboard_condition_3_collides_with_the_hidden_rc_car():
    s, result = _shared("condition_3", "policy: onboard")
    o = result.outcome
    assert o.collision and o.collision_with == "rc_car"
    assert o.collision_speed_mps > 2.0  # side impact by the 3 m/s RC car
    # Perpendicular paths: |v_rc - v_rover| = sqrt(v_rc^2 + v_rover^2), the RC car at its set
    # speed and the rover as fast as it was at impact (never braked: it never saw the car).
    t, x = result.series["ego_state"]
    v_rover = math.hypot(x[3, -1], x[4, -1])  # the last sample, <= one log period before
    assert o.brake_onset_s is None and v_rover == pytest.approx(s.ego.cruise_speed_mps, abs=0.01)
    assert o.collision_speed_mps == pytest.approx(math.hypot(s.agents[0].speed_mps, v_rover), abs=0.01)
    assert o.threat_first_observable_s is None  # the lidar never saw it (seed 003 §3.1.2)


def _constant_velocity_min_gap(s, built) -> float:
    """The closest approach of the two footprints if both keep their start speed along their
    paths: the rover along +x, the RC car along -y (perpendicular, so both boxes stay
    axis-aligned and their distance is the norm of the per-axis separations)."""
    ego, car = built.ego, built.agents[0]
    assert ego.path.heading_at(0.0) == pytest.approx(0.0) and car.path.heading_at(0.0) == pytest.approx(-math.pi / 2)
    t = np.arange(0.0, s.simulation.duration_s, 1e-3)
    # start_s_m is the arc length of the front: the footprint centre is half a length behind.
    p_ego = ego.path.points_at(s.ego.start_s_m - ego.half_length + s.ego.cruise_speed_mps * t)
    p_car = car.path.points_at(s.agents[0].start_s_m - car.half_length + s.agents[0].speed_mps * t)
    dx = np.maximum(np.abs(p_car[:, 0] - p_ego[:, 0]) - (ego.half_length + car.half_width), 0.0)
    dy = np.maximum(np.abs(p_car[:, 1] - p_ego[:, 1]) - (ego.half_width + car.half_length), 0.0)
    return float(np.min(np.hypot(dx, dy)))


@pytest.mark.parametrize("name", ["condition_1", "condition_2"])
def test_onboard_conditions_1_2_pass_at_the_constant_velocity_gap_then_stop_at_the_far_wall(name):
    s, result = _simulate(name, "policy: onboard")
    o = result.outcome
    assert not o.collision and o.stopped
    assert o.brake_cause == "far_wall"
    assert o.stop_gap_m == pytest.approx(s.controller.stop_margin_m, abs=0.05)  # the controller's stop margin
    assert o.min_gap_m < 1.0
    # Blind to the RC car, the rover cruises through the encounter (brakes only for the far
    # wall, later): the gap is the constant-velocity closest approach. 3 cm: its path following
    # (speed within 0.5 %, 1 cm lateral) shifts it by up to about 2 cm.
    tg, gaps = result.series["gaps"]
    t_closest = tg[np.argmin(gaps[result.built.monitor.other_names.index("rc_car")])]
    assert o.brake_onset_s > t_closest
    assert o.min_gap_m == pytest.approx(_constant_velocity_min_gap(s, result.built), abs=0.03)


@pytest.mark.parametrize("name", ["condition_1", "condition_2", "condition_3"])
def test_connected_stops_without_collision(name):
    o = _shared(name, "policy: connected")[1].outcome
    assert not o.collision and o.stopped
    # The pole camera sees the whole hidden lane (tests/sensors/test_infrastructure_camera.py)
    # and the RC car starts on it (1.75, 0.75 + 3.0..4.5 m): its first capture, at t = 0, sees it.
    assert o.threat_first_observable_s is not None and o.threat_first_observable_s < 0.1
    assert o.threat_first_observable_s == 0.0


def test_connected_condition_3_brakes_for_the_rc_car_within_a_few_tenths():
    s, result = _shared("condition_3", "policy: connected")
    o = result.outcome
    assert o.brake_cause == "rc_car"
    # Camera frame + processing + the link's message period + V2I latency + one control period, at most.
    bound = (
        1 / s.infrastructure_camera.rate_hz
        + s.oracle.camera_processing_s
        + 1 / s.v2i.rate_hz
        + s.v2i.latency_s
        + 1 / s.controller.rate_hz
        + 1e-6
    )
    assert 0 < o.response_time_s <= bound
    # It was already slowing when it braked, so it stops within the full-brake distance.
    a = min(s.ego.dynamics.max_decel_mps2, GRAVITY * s.friction_mu)
    v = o.ego_speed_at_brake_mps
    assert v**2 / (2 * a) < o.braking_distance_m <= stopping_distance(v, s.ego.dynamics, s.friction_mu)


@pytest.mark.parametrize("policy", ["onboard", "connected"])
def test_fast_dynamics_keep_the_outcome(policy):
    # make sweep runs the plant and the actuators at 4 ms: the outcome, the gap and the impact
    # speed must be those of the 1 ms default.
    ref = _run("condition_3", f"policy: {policy}", "localization: ground_truth")
    fast = _run("condition_3", f"policy: {policy}", "localization: ground_truth", "simulation.plant_time_step_s: 0.004")
    assert (fast.collision, fast.stopped, fast.end_reason) == (ref.collision, ref.stopped, ref.end_reason)
    assert fast.min_gap_m == pytest.approx(ref.min_gap_m, abs=0.02)
    if ref.collision:
        assert fast.collision_speed_mps == pytest.approx(ref.collision_speed_mps, abs=0.1)
    else:
        assert fast.brake_onset_s == pytest.approx(ref.brake_onset_s, abs=0.02)


def test_oracle_reference_on_ground_truth_simulates_no_lidar():
    s = load_scenario(FILE, "condition_3", [ORACLE, "localization: ground_truth"])
    assert build(s).lidars == []  # nothing reads it: not simulated
    s = load_scenario(
        FILE, "condition_3", [ORACLE, "localization: ground_truth", "simulation.always_simulate_lidar: true"]
    )
    assert len(build(s).lidars) == len(s.ego.lidars)


def _without_timing(outcome_json: dict) -> dict:
    return {k: v for k, v in outcome_json.items() if k not in ("wall_time_s", "real_time_factor")}


def test_same_scenario_and_seed_give_the_same_outcome():
    # Two separate simulations of the same scenario: the shared one (built and run earlier in
    # this process) and a fresh one.
    a, b = _shared("condition_1", "policy: connected")[1].outcome, _run("condition_1", "policy: connected")
    assert _without_timing(a.to_json()) == _without_timing(b.to_json())


def _replay_animation(html: str) -> dict:
    """The Meshcat recording in a StaticHtml page: its set_animation message (msgpack, base64),
    as {path: {track name: [(frame, value), ...]}} and its frame rate."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    (message,) = [m for m in (msgpack.unpackb(base64.b64decode(b)) for b in blobs) if m.get("type") == "set_animation"]
    tracks, fps = {}, set()
    for a in message["animations"]:
        fps.add(a["clip"]["fps"])
        tracks[a["path"]] = {tr["name"]: [(k["time"], k["value"]) for k in tr["keys"]] for tr in a["clip"]["tracks"]}
    (rate,) = fps
    return {"tracks": tracks, "fps": rate}


def test_cli_run_writes_summary_series_and_replay(tmp_path):
    overrides = ["policy: onboard", ORACLE]
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "lbdrake.cli",
            "run",
            str(FILE),
            "--scenario",
            "condition_3",
            "--set",
            overrides[0],
            "--set",
            overrides[1],
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert "COLLISION with rc_car" in proc.stdout
    summary = json.loads((tmp_path / "summary.json").read_text())
    for key in (
        "collision",
        "collision_speed_mps",
        "stopped",
        "min_gap_m",
        "response_time_s",
        "braking_distance_m",
        "sim_time_s",
        "seed",
    ):
        assert key in summary
    # Wall-clock timing is written apart (timing.json), so that summary.json is reproducible.
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["wall_time_s"] > 0
    assert summary["collision"] is True and summary["seed"] == 3
    # The same scenario simulated here gives the summary field for field (deterministic seed).
    # (The same Scenario as the subprocess's: the overrides set different fields, in any order.)
    s, result = _shared("condition_3", "policy: onboard")
    assert s == load_scenario(FILE, "condition_3", overrides)
    assert summary == _without_timing(result.outcome.to_json())

    # The time series: every logged signal, sampled at log_rate_hz from 0 to the end of the run.
    assert (tmp_path / "timeseries.npz").stat().st_size > 0
    series = np.load(tmp_path / "timeseries.npz")
    assert set(series.files) == {f"{k}__{part}" for k in result.series for part in ("t", "data")}
    rate, t_end = s.simulation.log_rate_hz, summary["sim_time_s"]
    for k in result.series:
        t, data = series[f"{k}__t"], series[f"{k}__data"]
        assert len(t) == math.floor(t_end * rate + 1e-9) + 1 and data.shape[1] == len(t), k
        np.testing.assert_allclose(np.diff(t), 1 / rate, atol=1e-9)
    assert series["ego_state__data"].shape[0] == 6
    assert series["controller_status__data"].shape[0] == len(ControllerStatus.get_fields())

    # The replay holds the recording of this run: the rover's animated track at the publish rate
    # up to the end, where the logged state puts it.
    html = (tmp_path / "replay.html").read_text()
    assert "<html" in html.lower() and len(html) > 100_000
    replay = _replay_animation(html)
    assert replay["fps"] == s.visualization.publish_rate_hz
    keys = replay["tracks"]["/drake/scene/rover/body"][".position"]
    frames = np.array([k for k, _ in keys], float)
    assert frames[-1] / replay["fps"] == pytest.approx(t_end, abs=1 / replay["fps"])
    t, x = series["ego_state__t"], series["ego_state__data"]
    xy = np.array([v[:2] for _, v in keys])
    logged = np.column_stack([np.interp(frames / replay["fps"], t, x[0]), np.interp(frames / replay["fps"], t, x[1])])
    deviation = np.linalg.norm(xy - logged, axis=1)
    # Within a plant step (1 ms at 1.2 m/s) of the log; Meshcat's frame numbering (truncated
    # t x fps) can file a frame one number early: at most one frame of motion.
    assert np.median(deviation) < 0.002
    assert deviation.max() <= s.ego.cruise_speed_mps / replay["fps"] + 0.002
