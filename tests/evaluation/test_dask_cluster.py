"""A real Dask cluster: a scheduler and two workers started from their own command lines (as
README shows), a sweep run on them through ``--scheduler``; its rows equal a local run's."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import REPO, SCENARIOS
from lbdrake.evaluation.sweep import SweepPlan, outcome_fields, parse_vary, read_rows, sweep

FILE = str(SCENARIOS / "blind_corner.yaml")
CHEAP = ("perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 1.5")
VARY = ["agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)", "policy=choice(onboard, connected)"]
DASK = str(Path(sys.executable).with_name("dask"))


def _start(args, log):
    return subprocess.Popen([DASK, *args], cwd=REPO, start_new_session=True, stdout=log, stderr=subprocess.STDOUT)


def _wait_for(path: Path, what: str, procs, timeout=60.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if path.exists() and path.stat().st_size > 0:
            return
        assert all(p.poll() is None for p in procs), f"{what}: a cluster process exited"
        time.sleep(0.2)
    raise AssertionError(f"{what}: not up after {timeout} s")


def test_a_sweep_on_a_scheduler_and_two_workers_started_by_hand_equals_a_local_run(tmp_path):
    plan = SweepPlan(FILE, "condition_3", CHEAP, parse_vary(VARY), 4, 3)
    sweep(plan, tmp_path / "local", workers=1, progress=False, log=lambda m: None)

    info = tmp_path / "scheduler.json"
    log = open(tmp_path / "cluster.log", "w")
    procs = [
        _start(
            ["scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(info)], log
        )
    ]
    try:
        _wait_for(info, "dask scheduler", procs)
        address = json.loads(info.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        # Two single-threaded workers (one trial at a time each), as README starts them.
        procs += [
            _start(["worker", address, "--nthreads", "1", "--no-dashboard", "--name", f"w{k}"], log) for k in range(2)
        ]
        from distributed import Client

        with Client(address, timeout="10s") as client:
            client.wait_for_workers(2, timeout=60)
            workers = client.scheduler_info()["workers"]
            assert len(workers) == 2 and all(w["nthreads"] == 1 for w in workers.values())
        sweep(plan, tmp_path / "cluster", scheduler=address, progress=False, log=lambda m: None)
    finally:
        for p in procs:
            os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
        log.close()

    _, local = read_rows(tmp_path / "local" / "results.csv")
    _, remote = read_rows(tmp_path / "cluster" / "results.csv")
    assert [r["status"] for r in remote] == ["ok"] * 4
    for a, b in zip(local, remote):
        for field in ["trial", "seed", "vary:policy", "vary:agents[0].speed_mps", *outcome_fields()]:
            assert a[field] == b[field], (field, a[field], b[field])
    # Both workers took trials.
    _, timing = read_rows(tmp_path / "cluster" / "timing.csv")
    assert len({t["worker"] for t in timing}) == 2
