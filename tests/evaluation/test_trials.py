"""The trial engine: one run_trial for reproduce and sweep, the JSON and CSV result stores
(resume, torn and garbled records), and the same worker settings on every executor."""

import ast
import json
import os

import pytest

from conftest import REPO, SCENARIOS
from lbdrake.evaluation import seed003, trials
from lbdrake.evaluation.sweep import SweepPlan, outcome_fields, parse_vary, read_rows, sweep
from lbdrake.evaluation.trials import CsvFile, Done, InProcess, JsonFolder, Trial, run_pending

FILE = str(SCENARIOS / "blind_corner.yaml")
# A cheap real trial: the oracle reference, ground-truth localization, 0.3 s of condition 3.
SHORT = ("perception_source: oracle", "localization: ground_truth", "simulation.duration_s: 0.3")


def _trial(key, header=None, overrides=SHORT, measure=None):
    return Trial(key, FILE, "condition_3", tuple(overrides), header or dict(key=key), measure)


def _fake_run_trial(calls, error_keys=()):
    def fake(trial):
        calls.append(trial.key)
        if trial.key in error_keys:
            return dict(trial.header, status="error", error="RuntimeError: boom\nsecond line")
        return dict(
            trial.header,
            status="ok",
            collision=False,
            stopped=True,
            threat="rc_car",
            brake_cause="rc_car",
            min_gap_m=1.0,
            wall_time_s=0.5,
            real_time_factor=2.0,
        )

    return fake


def measure_worker(result) -> dict:
    """A trial measure that reports the worker's settings (module level: it pickles), and the
    page faults of freeing and making again a 1 MiB array (256 pages; numpy asks for huge pages from 4 MiB): what a sensor frame's
    images and scans cost when freed memory goes back to the kernel at once."""
    import resource

    import numpy as np

    from lbdrake.geometry import scene_raycaster

    np.ones(1 << 17)  # made and freed once: from here on its memory can be reused
    before = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt
    for _ in range(20):
        np.ones(1 << 17)
    faults = resource.getrusage(resource.RUSAGE_THREAD).ru_minflt - before
    return dict(
        worker_raycast_env=os.environ.get("LBDRAKE_RAYCAST_THREADS"),
        worker_omp_env=os.environ.get("OMP_NUM_THREADS"),
        worker_raycast_threads=scene_raycaster.RAYCAST_THREADS,
        worker_faults_per_1mib_array=faults / 20,
        sim_time=result.outcome.sim_time_s,
    )


def test_one_run_trial_in_the_package():
    # Neither reproduce nor sweep keeps a trial runner of its own.
    defined = []
    for path in (REPO / "lbdrake").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and "run" in node.name and "trial" in node.name:
                defined.append((path.relative_to(REPO).as_posix(), node.name))
    assert defined == [("lbdrake/evaluation/trials.py", "run_trial")]


def test_reproduce_and_sweep_run_every_trial_through_run_trial(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(trials, "run_trial", _fake_run_trial(calls))
    report = seed003.reproduce(tmp_path / "seed003", parts=("table8",), table_trials=1, jobs=1, progress=lambda m: None)
    specs = seed003.table8_specs(1)
    assert calls == [f"table8/{s.key}" for s in specs] and "Seed 003 table 8" in report
    calls.clear()
    plan = SweepPlan(FILE, "condition_3", SHORT, parse_vary(["friction_mu=uniform(0.5, 0.85)"]), 4, 0)
    sweep(plan, tmp_path / "sweep", executor=InProcess(), progress=False, log=lambda m: None)
    assert sorted(calls) == ["0", "1", "2", "3"]
    _, rows = read_rows(tmp_path / "sweep" / "results.csv")
    assert [r["status"] for r in rows] == ["ok"] * 4


def test_run_trial_records_the_header_the_outcome_and_the_measure():
    header = dict(key="k", trial=7, seed=5)
    rec = trials.run_trial(_trial("k", header, SHORT + ("seed: 5",), measure_worker))
    keys = list(rec)
    # The header leads, then the status, then the outcome's fields and the measure's.
    assert keys[:4] == ["key", "trial", "seed", "status"] and rec["status"] == "ok"
    assert set(outcome_fields()) <= set(keys) and rec["seed"] == 5 and rec["sim_time"] == rec["sim_time_s"]
    assert rec["sim_time_s"] == pytest.approx(0.3)
    bad = trials.run_trial(_trial("bad", dict(key="bad"), SHORT + ("friction_mu: -1",)))
    assert bad["status"] == "error" and bad["error"].startswith("ScenarioError: ") and "friction_mu" in bad["error"]
    assert "Traceback" in bad["traceback"] and "collision" not in bad


def test_json_store_reruns_errors_and_garbled_files_and_keeps_ok_ones(tmp_path, monkeypatch):
    store = JsonFolder(tmp_path)
    ts = [_trial(f"part/t{i}") for i in range(5)]
    for t in ts[:2]:
        store.put(Done(t, dict(t.header, status="ok", collision=False)))
    store.put(Done(ts[2], dict(ts[2].header, status="error", error="RuntimeError: boom")))
    store.path(ts[3]).write_text('{"key": "part/t3", "status": "o')  # torn by a killed run
    store.path(ts[4]).write_text("[1, 2]\n")  # garbled
    kept = {t.key: store.path(t).read_bytes() for t in ts[:2]}
    recorded = store.recorded(ts)
    assert sorted(recorded) == ["part/t0", "part/t1"]
    calls = []
    monkeypatch.setattr(trials, "run_trial", _fake_run_trial(calls))
    with InProcess() as ex:
        run_pending([t for t in ts if t.key not in recorded], store, ex)
    assert calls == ["part/t2", "part/t3", "part/t4"]
    assert {t.key: store.path(t).read_bytes() for t in ts[:2]} == kept
    assert all(json.loads(store.path(t).read_text())["status"] == "ok" for t in ts)
    assert sorted(store.recorded(ts)) == [t.key for t in ts] and not list(tmp_path.rglob("*.tmp"))


def test_csv_store_reruns_torn_and_garbled_rows_and_keeps_recorded_ones(tmp_path, monkeypatch):
    columns = ["trial", "status", "error", "seed", "collision"]
    store = CsvFile(tmp_path, columns)
    ts = [_trial(str(i), dict(trial=i, seed=10 + i)) for i in range(6)]
    calls = []
    monkeypatch.setattr(trials, "run_trial", _fake_run_trial(calls, error_keys={"1"}))
    with InProcess() as ex:
        run_pending(ts[:3], store, ex)
    results = tmp_path / "results.csv"
    good = results.read_text()
    # A garbled row (cells missing), then a row torn by a killed sweep.
    results.write_text(good + "3,ok\n" + "4,ok,,14,fa")
    recorded = store.recorded(ts)
    # Every complete row counts, the one recorded with its error too.
    assert sorted(recorded) == ["0", "1", "2"] and recorded["1"]["status"] == "error"
    assert recorded["1"]["error"] == "RuntimeError: boom second line"  # one line in a cell
    assert results.read_text() == good + "3,ok\n"  # the torn line is cut
    calls.clear()
    with InProcess() as ex:
        run_pending([t for t in ts if t.key not in recorded], store, ex)
    assert calls == ["3", "4", "5"]
    rows = store.finish(ts)
    assert [r["trial"] for r in rows] == ["0", "1", "2", "3", "4", "5"]
    assert results.read_text() == good + "".join(f"{i},ok,,{10 + i},false\n" for i in (3, 4, 5))
    _, timing = read_rows(tmp_path / "timing.csv")
    assert sorted(r["trial"] for r in timing) == [str(i) for i in range(6)]
    assert all(float(r["trial_wall_s"]) >= 0 and r["worker"] for r in timing)


@pytest.mark.parametrize("executor", ["process_pool", "dask"])
def test_every_executor_runs_its_workers_on_one_raycast_and_one_openmp_thread_reusing_freed_memory(
    executor, monkeypatch
):
    monkeypatch.delenv("LBDRAKE_RAYCAST_THREADS", raising=False)
    before = dict(os.environ)
    ex = trials.ProcessPool(1) if executor == "process_pool" else trials.DaskCluster(workers=1)
    with ex:
        (done,) = list(ex.run([_trial("w", measure=measure_worker)]))
    rec = done.record
    assert rec["status"] == "ok", rec.get("error")
    assert (rec["worker_raycast_env"], rec["worker_omp_env"], rec["worker_raycast_threads"]) == ("1", "1", 1)
    # A freed array's memory is reused, not faulted in again page by page (Dask's nanny starts
    # its workers with MALLOC_TRIM_THRESHOLD_=65536, which without reuse_freed_memory costs
    # all 256 pages of it every time).
    assert rec["worker_faults_per_1mib_array"] < 32
    assert rec["sim_time"] == pytest.approx(0.3) and done.wall_s > 0
    # This process's own environment is left as it was (Dask's nannies themselves put their
    # pre-spawn variables, OMP_NUM_THREADS among them, into it: only ours is checked there).
    if executor == "process_pool":
        assert dict(os.environ) == before
    assert "LBDRAKE_RAYCAST_THREADS" not in os.environ


_DIAGRAMS = []


def _keep_weak_diagram(result) -> dict:
    import weakref

    _DIAGRAMS.append(weakref.ref(result.built.diagram))
    return {}


def _free_thread_keys() -> int | None:
    """How many more thread-local keys this process can make (glibc: 1,024 in all), or None
    where there is no pthread_key_create to ask."""
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        create, delete = libc.pthread_key_create, libc.pthread_key_delete
    except (OSError, AttributeError):
        return None
    keys = []
    while len(keys) < 100_000:
        key = ctypes.c_uint()
        if create(ctypes.byref(key), None) != 0:
            break
        keys.append(key.value)
    for key in keys:
        delete(key)
    return len(keys)


def test_a_finished_trials_diagram_is_freed():
    # pydrake keeps diagrams with Python systems alive for good (drake#22515): a sweep worker
    # running hundreds of sensor-stack trials grew by ~50 MB a trial until the machine ran out
    # of memory. run_trial releases each trial's diagram once its record is made, and with it
    # what its Python systems kept: every ray caster, whose Embree devices each hold one of the
    # process's thread-local keys (a worker that ran out of them, after ~200 trials, crashed in
    # Open3D).
    import gc

    from lbdrake.geometry.scene_raycaster import SceneRaycaster

    def alive_raycasters():
        gc.collect()
        return sum(isinstance(o, SceneRaycaster) for o in gc.get_objects())

    _DIAGRAMS.clear()
    before = alive_raycasters()  # other tests' built scenarios in this process keep theirs
    raycasters, keys = [], []
    for k in range(3):
        rec = trials.run_trial(
            _trial(
                f"t{k}",
                overrides=("policy: connected", "ego.stereo.mode: fast", "simulation.duration_s: 0.2"),
                measure=_keep_weak_diagram,
            )
        )
        assert rec["status"] == "ok"
        raycasters.append(alive_raycasters())
        keys.append(_free_thread_keys())
    assert len(_DIAGRAMS) == 3 and all(ref() is None for ref in _DIAGRAMS)
    assert raycasters == [before] * 3
    # The first trial may take keys for good (a library's first use); the next take none.
    if keys[0] is not None:
        assert keys[1] == keys[2], keys


def _hog_once(marker: str, mib: int) -> str:
    """Grows past the worker's memory limit the first time (then the nanny must restart the
    worker and Dask run this again), returns at once the second time."""
    import pathlib
    import time

    import numpy as np

    m = pathlib.Path(marker)
    if m.exists():
        return "rerun on a fresh worker"
    m.write_text("1")
    block = np.ones(mib * 2**20 // 8)  # touched: resident
    time.sleep(30)
    return f"not restarted ({block.size})"


def _memory_fractions(dask_worker):
    m = dask_worker.memory_manager
    return m.memory_target_fraction, m.memory_spill_fraction, m.memory_pause_fraction


def test_a_local_worker_past_its_memory_limit_is_restarted_and_its_trial_run_again(tmp_path, monkeypatch):
    # Each sensor-stack trial leaves some native memory behind in its worker; the local cluster
    # gives every worker a memory limit, never pauses it, and restarts it past the limit.
    import psutil

    share = 1500 * 2**20 / psutil.virtual_memory().total  # a 1.5 GiB limit
    monkeypatch.setattr(trials, "WORKER_MEMORY_SHARE", share)
    with trials.DaskCluster(workers=1) as cluster:
        info = cluster.client.scheduler_info()["workers"]
        assert [w["memory_limit"] for w in info.values()] == [trials.worker_memory_limit(1)]
        # Never paused (a paused worker takes no trial until its memory falls, which a leak
        # never does: the sweep stalled), never spilling.
        fractions = cluster.client.run(_memory_fractions)
        assert list(fractions.values()) == [(False, False, False)]
        (before,) = cluster.client.run(_name_and_pid).values()
        fut = cluster.client.submit(_hog_once, str(tmp_path / "marker"), 2500, pure=False)
        assert fut.result(timeout=120) == "rerun on a fresh worker"
        # Under the same name in a new process: how the trial engine counts restarts.
        (after,) = cluster.client.run(_name_and_pid).values()
        assert after[0] == before[0] and after[1] != before[1]
        assert trials.worker_restarts({before[0]: {before[1], after[1]}}) == 1


def _name_and_pid(dask_worker):
    return dask_worker.name, os.getpid()
