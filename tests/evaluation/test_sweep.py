"""Sweeps on Dask: completion, kill + resume, failing trials, the report, and bad input."""

import dataclasses as dc
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import REPO, SCENARIOS
from lbdrake.evaluation.sweep import SweepPlan, outcome_fields, parse_vary, read_rows, sweep
from lbdrake.evaluation.trials import InProcess, restarts_line, worker_restarts
from lbdrake.scenario import ScenarioError, load_scenario
from lbdrake.versions import source_hash

FILE = str(SCENARIOS / "blind_corner.yaml")
# Cheap trials: the oracle reference and ground-truth localization, 2 s of condition 3.
CHEAP = ("perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 2.0")
VARY = ["agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)", "policy=choice(onboard, connected)"]


def _plan(trials, seed=0, sets=CHEAP, vary=VARY):
    return SweepPlan(FILE, "condition_3", tuple(sets), parse_vary(vary), trials, seed)


def _cli(out, trials, *extra):
    cmd = [
        sys.executable,
        "-m",
        "lbdrake.cli",
        "sweep",
        FILE,
        "--scenario",
        "condition_3",
        "--trials",
        str(trials),
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
    ]
    for s in CHEAP:
        cmd += ["--set", s]
    for v in VARY:
        cmd += ["--vary", v]
    return cmd + list(extra)


def test_sweep_killed_midway_and_resumed_gives_the_uninterrupted_file(tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    sweep(_plan(5), whole, workers=2, progress=False, log=lambda m: None)
    cols, rows = read_rows(whole / "results.csv")
    assert [int(r["trial"]) for r in rows] == list(range(5))
    assert all(r["status"] == "ok" for r in rows)
    assert {r["vary:policy"] for r in rows} <= {"onboard", "connected"}

    proc = subprocess.Popen(
        _cli(killed, 5), cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.time() + 240
        while time.time() < deadline:
            _, done = read_rows(killed / "results.csv") if (killed / "results.csv").exists() else ([], [])
            if len(done) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the sweep finished before it could be killed"
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    _, partial = read_rows(killed / "results.csv")
    assert 2 <= len(partial) < 5
    resumed = subprocess.run(_cli(killed, 5, "--resume"), cwd=REPO, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{len(partial)} on disk, {5 - len(partial)} to run" in resumed.stdout
    assert (killed / "results.csv").read_bytes() == (whole / "results.csv").read_bytes()
    runs = json.loads((killed / "sweep.json").read_text())["runs"]  # one record per invocation
    assert len(runs) == 2 and "finished" not in runs[0]  # the killed one never finished
    assert runs[1]["trials_on_disk"] == len(partial) and runs[1]["trials_run"] == 5 - len(partial)


class _RestartingWorker(InProcess):
    """Runs the trials here, as one worker named "0" whose process is replaced after each
    ``every`` trials (what a Dask nanny does to a worker past its memory limit)."""

    def __init__(self, every: int):
        self.every = every

    def run(self, trials):
        for k, done in enumerate(super().run(trials)):
            yield dc.replace(done, worker="0", pid=1000 + k // self.every)


def test_worker_restarts_are_reported_and_recorded_with_the_run(tmp_path):
    # Two restarts among five trials (processes 1000, 1000, 1001, 1001, 1002): one line in the
    # log and the count in the run's record; the rows are the plan's as always.
    logs = []
    sweep(_plan(5), tmp_path, executor=_RestartingWorker(2), progress=False, log=logs.append)
    lines = [m for m in logs if "worker restart" in m]
    assert len(lines) == 1 and lines[0].startswith("2 worker restarts ")
    assert json.loads((tmp_path / "sweep.json").read_text())["runs"][-1]["worker_restarts"] == 2
    assert [int(r["trial"]) for r in read_rows(tmp_path / "results.csv")[1]] == list(range(5))
    # None without a restart, and one worker's restarts do not count another's processes.
    assert restarts_line(0) is None
    assert worker_restarts({"0": {7}, "1": {8}}) == 0 and worker_restarts({"0": {7, 9}, "1": {8}}) == 1


def test_resuming_trials_run_by_other_code_warns_that_the_rows_would_mix(tmp_path):
    plan, out, logs = _plan(1), tmp_path / "sweep", []
    sweep(plan, out, executor=InProcess(), progress=False, log=logs.append)
    sweep(plan, out, executor=InProcess(), progress=False, resume=True, log=logs.append)
    assert not [m for m in logs if "other lbdrake code" in m]  # the same code: no warning
    settings = json.loads((out / "sweep.json").read_text())
    assert settings["runs"][0]["versions"]["lbdrake_source"] == source_hash()
    settings["runs"][0]["versions"]["lbdrake_source"] = "0123456789abcdef"  # as if the code changed since
    (out / "sweep.json").write_text(json.dumps(settings))
    logs.clear()
    sweep(plan, out, executor=InProcess(), progress=False, resume=True, log=logs.append)
    warnings = [m for m in logs if "other lbdrake code" in m]
    assert len(warnings) == 1 and "0123456789abcdef" in warnings[0] and source_hash() in warnings[0]
    assert str(out) in warnings[0]


def test_a_failing_trial_is_recorded_and_the_sweep_goes_on(tmp_path):
    # A camera detector that can never fire fails calibration when its trial builds (sensor perception); oracle
    # trials of the same sweep run. Pick a sweep seed whose first three trials mix both.
    vary = ["perception_source=choice(oracle, sensors)"]
    duration_s = 1.0
    sets = (
        "policy: connected",
        "localization: ground_truth",
        "infrastructure_camera.detector.diff_threshold: 255",
        f"simulation.duration_s: {duration_s}",
        "ego.stereo.mode: fast",
    )
    seed = next(
        s
        for s in range(50)
        if len({_plan(3, s, sets, vary).trial_overrides(i)[1]["perception_source"] for i in range(3)}) == 2
    )
    plan = _plan(3, seed, sets, vary)
    sweep(plan, tmp_path, workers=2, progress=False, log=lambda m: None)
    _, rows = read_rows(tmp_path / "results.csv")
    assert [int(r["trial"]) for r in rows] == [0, 1, 2]
    for i, r in enumerate(rows):
        # Each row is the plan's trial i: its sampled value and its seed.
        assert r["vary:perception_source"] == plan.trial_overrides(i)[1]["perception_source"]
        assert int(r["seed"]) == seed + i
        if r["vary:perception_source"] == "sensors":
            assert r["status"] == "error" and "calibration found the agents" in r["error"]
            assert "\n" not in r["error"] and all(r[f] == "" for f in outcome_fields())
        else:
            # The oracle trial ran its whole duration on its own settings.
            assert r["status"] == "ok" and r["error"] == "" and r["collision"] in ("true", "false")
            assert (r["end_reason"], r["policy"], r["perception_source"]) == ("duration", "connected", "oracle")
            assert float(r["sim_time_s"]) == pytest.approx(duration_s)
    errors = [r["trial"] for r in rows if r["status"] == "error"]

    from lbdrake.evaluation.report import write_report

    paths = write_report(tmp_path)
    assert (tmp_path / "report.html").exists() and (tmp_path / "outcome_map.png").stat().st_size > 1000
    page = (tmp_path / "report.html").read_text()
    assert "calibration found the agents" in page
    assert all(f"<li>trial {i}: " in page for i in errors) and page.count("<li>trial ") == len(errors)
    summary = json.loads((tmp_path / "summary.json").read_text())["summary"]
    assert sum(s["trials"] for s in summary) == 3 and sum(s["errors"] for s in summary) == len(errors)
    assert {s["policy"]: s["trials"] for s in summary if s["errors"] == 0} == {"connected": 3 - len(errors)}
    assert any(p.name == "distributions.png" for p in paths)


def test_a_varied_seed_is_the_trials_seed():
    # --vary seed=... sets the trial's scenario seed (and the row's seed column); else seed + i.
    plan = _plan(3, seed=40, vary=["seed=randint(7, 7)"])
    fixed = _plan(3, seed=40)
    for i in range(3):
        t = plan.trial(i)
        assert t.header["seed"] == 7 and load_scenario(t.file, t.scenario, t.overrides).seed == 7
        t = fixed.trial(i)
        assert t.header["seed"] == 40 + i and load_scenario(t.file, t.scenario, t.overrides).seed == 40 + i


@pytest.mark.parametrize(
    "vary, trials, message",
    [
        (["agents[0].sped_mps=uniform(1, 2)"], 3, "unknown field 'agents[0].sped_mps'"),
        (["friction_mu=uniform(0.9, 0.1)"], 3, "uniform(a, b) needs two numbers a < b"),
        (["friction_mu=gauss(1, 2)"], 3, "unknown distribution"),
        (["friction_mu=uniform(-1, 0.5)"], 3, "friction_mu"),
        (["policy=choice(onboard, teleport)"], 3, "policy"),
        (["friction_mu"], 3, "expected 'key=distribution'"),
        ([], 0, "--trials: must be > 0"),
    ],
)
def test_bad_sweep_input_fails_before_any_trial(tmp_path, vary, trials, message):
    with pytest.raises(ScenarioError) as e:
        sweep(_plan(trials, vary=vary), tmp_path, progress=False, log=lambda m: None)
    assert message in str(e.value)
    assert not (tmp_path / "results.csv").exists()


def test_unreachable_scheduler_is_a_clear_error(tmp_path, monkeypatch):
    from lbdrake.evaluation import trials

    monkeypatch.setattr(trials, "SCHEDULER_CONNECT_TIMEOUT", "1s")  # the same error, sooner
    with pytest.raises(ScenarioError, match="cannot reach the Dask scheduler"):
        sweep(_plan(2), tmp_path, scheduler="tcp://127.0.0.1:9", progress=False, log=lambda m: None)
    assert not (tmp_path / "results.csv").exists()


def _synthetic_sweep(folder, n=200):
    """A sweep folder whose rover clears the junction exactly when the V2I latency is < 0.25 s."""
    from lbdrake.evaluation.sweep import RESULTS, TIMING, outcome_fields

    rng = np.random.default_rng(3)
    cols = ["trial", "status", "error", "seed", "vary:policy", "vary:v2i.latency_s", "vary:v2i.loss", *outcome_fields()]
    lines = [",".join(cols)]
    for i in range(n):
        lat, loss = rng.uniform(0, 0.5), rng.uniform(0, 0.5)
        row = dict(
            trial=i,
            status="ok",
            seed=i,
            **{
                "vary:policy": "connected_cautious",
                "vary:v2i.latency_s": lat,
                "vary:v2i.loss": loss,
                "collision": "false",
                "stopped": "true",
                "junction_clear_s": 5.0 if lat < 0.25 else "",
            },
        )
        lines.append(",".join(str(row.get(c, "")) for c in cols))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RESULTS).write_text("\n".join(lines) + "\n")
    (folder / TIMING).write_text("trial,wall_time_s,real_time_factor,trial_wall_s,worker\n")
    return folder


def test_report_maps_the_requested_rate_over_the_requested_keys(tmp_path):
    from lbdrake.evaluation.report import map_rates, parse_map, write_report

    folder = _synthetic_sweep(tmp_path / "s")
    _, rows = read_rows(folder / "results.csv")
    bx, by, rate = map_rates(rows, "v2i.latency_s", "v2i.loss", "cleared", bins=2)
    assert bx[1] == pytest.approx(0.25, abs=0.01)  # two latency bins, split near 0.25 s
    assert np.allclose(rate[0], 1.0, atol=0.05) and np.allclose(rate[1], 0.0, atol=0.05)
    paths = write_report(
        folder, [parse_map("v2i.latency_s,v2i.loss,collision"), parse_map("v2i.latency_s,v2i.loss,cleared")]
    )
    assert {"outcome_map.png", "outcome_map_2.png", "report.html"} <= {p.name for p in paths}
    with pytest.raises(ScenarioError, match="'v2i.latency' is not a numeric --vary key"):
        write_report(folder, [parse_map("v2i.latency,v2i.loss")])
    with pytest.raises(ScenarioError, match="unknown rate 'speed'"):
        parse_map("v2i.latency_s,v2i.loss,speed")


def test_sweep_with_a_bad_map_fails_before_any_trial(tmp_path):
    r = subprocess.run(
        _cli(tmp_path / "s", 2, "--report", "--map", "friction_mu,v2i.loss"),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and "--map: 'friction_mu' is not a --vary key of this sweep" in r.stderr
    assert not (tmp_path / "s" / "results.csv").exists()


def test_distributions_read_numbers_as_users_write_them():
    # YAML 1.2 numbers, as in scenario files: an exponent needs neither a dot nor a sign.
    from lbdrake.evaluation.sweep import parse_distribution

    assert parse_distribution("uniform(1, 1e3)", "--vary").args == (1, 1000.0)
    assert parse_distribution("normal(2.975, 6.81e-1)", "--vary").args == (2.975, 0.681)
    assert parse_distribution("1e-3", "--vary").args == (0.001,)


def test_histogram_bins_of_coinciding_values_are_drawable():
    # A small sweep's metric can take one value up to a few ulps: 30 bins over that range are
    # refused by matplotlib; the report's shared edges give them a width of the value's scale.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lbdrake.evaluation.report import _bin_edges

    values = [0.4412, 0.4412 + 1e-16, 0.4412 - 1e-16]
    edges = _bin_edges(values)
    assert len(edges) == 31 and np.all(np.diff(edges) > 0) and edges[0] < min(values) and max(values) < edges[-1]
    fig, ax = plt.subplots()
    counts, _, _ = ax.hist(values, bins=edges)
    plt.close(fig)
    assert counts.sum() == 3
    assert np.allclose(_bin_edges([0.0, 3.0])[[0, -1]], [0.0, 3.0])
