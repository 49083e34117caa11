"""The trial engine of ``lbdrake reproduce`` and ``lbdrake sweep``: one trial, where its record
goes, and where it runs.

A ``Trial`` is a scenario file, a scenario in it and YAML overrides applied in order, plus the
fields that lead its record (what the trial is: its plan's key, seed, sampled values, ...).
``run_trial`` builds the trial's own diagram in this process, simulates it and returns its
record: those fields, ``status`` and every outcome field, or the error it raised (recorded with
the trial: the run goes on). Drake systems never leave the process that built them; only trials
and records travel.

Records go to a result store, both resumable (a killed run, started again, runs only what is
missing):

- ``JsonFolder``: one file per trial, ``<root>/<trial key>.json``, written atomically. Only a
  file that parses and says ``status: ok`` counts: a trial recorded with an error, or a torn or
  garbled file, runs again.
- ``CsvFile``: ``results.csv`` with fixed columns, one row appended (flushed and synced) per
  finished trial, and ``timing.csv`` for the wall-clock times that differ from run to run. Every
  complete row counts, a trial recorded with an error too; a torn or garbled row runs again.
  ``finish`` rewrites the file in trial order (atomically) once every trial is in, so a
  killed-and-resumed run ends with the same file as an uninterrupted one.

Trials run on an executor, each yielding the trials as they complete: ``InProcess`` (one after
the other, here), ``ProcessPool`` (local worker processes) or ``DaskCluster`` (a local Dask
cluster, or an existing scheduler). Every worker runs one trial at a time with the same
settings, ``worker_env()``: one ray-cast thread (``LBDRAKE_RAYCAST_THREADS``, read by
``lbdrake/geometry/scene_raycaster.py`` when it is imported) and one OpenMP thread, so that
workers sharing a machine do not fight over its cores. Ray casting is per ray, so the thread
count never changes a result. The workers of an external Dask cluster are started by their
owner: give them these variables (and ``--nthreads 1``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses as dc
import io
import json
import math
import multiprocessing as mp
import os
import time
import traceback
from pathlib import Path
from typing import Callable, Iterable, Iterator

from lbdrake.errors import ScenarioError

RESULTS = "results.csv"
TIMING = "timing.csv"
TIMING_COLUMNS = ("trial", "wall_time_s", "real_time_factor", "trial_wall_s", "worker")
# A CSV error cell stays one line and bounded.
MAX_CSV_ERROR = 500


# ---------------------------------------------------------------------------------------------
# One trial


@dc.dataclass(frozen=True)
class Trial:
    key: str                       # unique within its store (JsonFolder: the file's path under root)
    file: str
    scenario: str
    overrides: tuple[str, ...]
    header: dict                   # the fields that lead the record
    # Extra record fields from the finished run (RunResult -> dict); a module-level function, so
    # that the trial pickles into a worker.
    measure: Callable | None = None


def run_trial(trial: Trial) -> dict:
    """Runs one trial in this process; returns its record (header, status, outcome fields and
    the measure's fields), or the header with the error and its traceback."""
    from lbdrake.scenario import load_scenario
    from lbdrake.sim.runner import simulate

    record = dict(trial.header)
    try:
        scenario = load_scenario(trial.file, trial.scenario, trial.overrides)
        result = simulate(scenario, name=trial.scenario)
        record.update(status="ok", **result.outcome.to_json())
        if trial.measure is not None:
            record.update(trial.measure(result))
    except Exception as e:     # recorded with the trial; the run goes on
        record.update(status="error", error=f"{type(e).__name__}: {e}",
                      traceback=traceback.format_exc(limit=4))
    return record


@dc.dataclass
class Done:
    """A finished trial: its record, the worker that ran it and its wall time there (build and
    simulation; None when the worker died)."""
    trial: Trial
    record: dict
    worker: str | None = None
    wall_s: float | None = None


def failed(trial: Trial, error: BaseException) -> Done:
    """The record of a trial whose worker died running it."""
    return Done(trial, dict(trial.header, status="error", error=f"worker: {type(error).__name__}: {error}"))


def _work(trial: Trial) -> Done:
    t0 = time.perf_counter()
    record = run_trial(trial)
    return Done(trial, record, _worker_name(), time.perf_counter() - t0)


def _work_in_dask(trial: Trial, env: dict) -> Done:
    # Workers of an external cluster may not have been started with the settings; a fresh one
    # takes them here, before its first trial loads Open3D and the ray caster.
    for k, v in env.items():
        os.environ.setdefault(k, v)
    return _work(trial)


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().name
    except Exception:          # not in a Dask worker (or no distributed installed)
        return f"pid{os.getpid()}"


# ---------------------------------------------------------------------------------------------
# Executors


def worker_env() -> dict:
    """The environment of every trial worker: one ray-cast thread (unless the caller set
    LBDRAKE_RAYCAST_THREADS) and one OpenMP thread."""
    return {"LBDRAKE_RAYCAST_THREADS": os.environ.get("LBDRAKE_RAYCAST_THREADS", "1"), "OMP_NUM_THREADS": "1"}


@contextlib.contextmanager
def worker_settings():
    """``worker_env()`` in this process's environment inside the block (restored after): it
    reaches the processes started inside and the libraries first loaded inside."""
    env = worker_env()
    before = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield env
    finally:
        for k, v in before.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class InProcess:
    """Runs the trials here, one after the other."""

    workers = 1

    def __enter__(self):
        self._settings = worker_settings()
        self._settings.__enter__()
        return self

    def __exit__(self, *exc):
        self._settings.__exit__(*exc)

    def run(self, trials: list[Trial]) -> Iterator[Done]:
        for trial in trials:
            yield _work(trial)


class ProcessPool:
    """Runs the trials on ``workers`` local processes (spawned: a fresh interpreter each, started
    with ``worker_env()``), one trial at a time each."""

    def __init__(self, workers: int):
        if workers <= 0:
            raise ScenarioError(f"--jobs: must be > 0, got {workers}")
        self.workers = workers

    def __enter__(self):
        # The children inherit the environment when they are spawned, before they import
        # anything; the pool spawns them as trials are submitted, inside this block.
        self._settings = worker_settings()
        self._settings.__enter__()
        self._pool = cf.ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"))
        return self

    def __exit__(self, *exc):
        try:
            self._pool.shutdown(cancel_futures=True)
        finally:
            self._settings.__exit__(*exc)

    def run(self, trials: list[Trial]) -> Iterator[Done]:
        futures = {self._pool.submit(_work, trial): trial for trial in trials}
        for fut in cf.as_completed(futures):
            try:
                yield fut.result()
            except Exception as e:     # the worker itself died
                yield failed(futures[fut], e)


class DaskCluster:
    """Runs the trials on Dask: on the scheduler at ``scheduler``, else on a local cluster of
    ``workers`` single-threaded processes started with ``worker_env()``. Entering connects (a
    ScenarioError when the scheduler cannot be reached); leaving closes what it started."""

    def __init__(self, scheduler: str | None = None, workers: int = 2):
        self.scheduler, self.workers = scheduler, workers
        self.client = self.cluster = None

    def __enter__(self):
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout="5s")
            except (OSError, TimeoutError, ValueError) as e:
                raise ScenarioError(f"--scheduler: cannot reach the Dask scheduler at '{self.scheduler}' "
                                    f"({e})") from None
            return self
        if self.workers <= 0:
            raise ScenarioError(f"--workers: must be > 0, got {self.workers}")
        self.cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                    dashboard_address=None, silence_logs=40, env=worker_env())
        self.client = Client(self.cluster)
        return self

    def __exit__(self, *exc):
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def run(self, trials: list[Trial]) -> Iterator[Done]:
        from distributed import as_completed

        env = worker_env()
        stamp = time.time_ns()
        futures = [self.client.submit(_work_in_dask, trial, env, key=f"lbdrake-trial-{n}-{stamp}", pure=False)
                   for n, trial in enumerate(trials)]
        trial_of = {f.key: trial for f, trial in zip(futures, trials)}
        for fut in as_completed(futures):
            try:
                done = fut.result()
            except Exception as e:     # the worker died running it (retried by Dask first)
                done = failed(trial_of[fut.key], e)
            fut.release()
            yield done


def run_pending(todo: list[Trial], store, executor, on_done: Callable[[Done], None] = lambda done: None) -> None:
    """Runs ``todo`` on the entered ``executor``; each record goes to ``store`` as it arrives."""
    store.open()
    try:
        for done in executor.run(todo):
            store.put(done)
            on_done(done)
    finally:
        store.close()


def run_into_folder(trials: list[Trial], out: Path, executor, progress: Callable[[str], None],
                    describe: Callable[[Done], str]) -> list[dict]:
    """Runs the trials not yet recorded in the JSON folder ``out`` on ``executor`` (resume) and
    returns every record, in the trials' order; ``describe`` gives each finished trial's line."""
    store = JsonFolder(out)
    records = store.recorded(trials)
    todo = [t for t in trials if t.key not in records]
    n = executor.workers
    progress(f"{len(trials)} trials: {len(trials) - len(todo)} already on disk, {len(todo)} to run "
             f"on {n} worker{'s' if n > 1 else ''}")
    count = 0

    def finished(done):
        nonlocal count
        count += 1
        records[done.trial.key] = done.record
        progress(f"  [{count}/{len(todo)}] {describe(done)}")

    if todo:
        with executor:
            run_pending(todo, store, executor, finished)
    return [records[t.key] for t in trials if t.key in records]


# ---------------------------------------------------------------------------------------------
# Result stores: recorded(trials) -> the records that need not run again, by trial key;
# open(); put(done); close().


class JsonFolder:
    """One JSON file per trial, ``root/<trial key>.json``."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def path(self, trial: Trial) -> Path:
        return self.root / f"{trial.key}.json"

    def recorded(self, trials: Iterable[Trial]) -> dict[str, dict]:
        out = {}
        for trial in trials:
            try:
                rec = json.loads(self.path(trial).read_text())
            except (OSError, ValueError):     # missing, or torn by a killed run: runs again
                continue
            if isinstance(rec, dict) and rec.get("status") == "ok":
                out[trial.key] = rec
        return out

    def open(self) -> None:
        pass

    def put(self, done: Done) -> None:
        path = self.path(done.trial)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(done.record, indent=1) + "\n")
        os.replace(tmp, path)           # atomic: a killed run never leaves half a file

    def close(self) -> None:
        pass


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def _line(columns, row) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def read_rows(path: Path) -> tuple[list[str], list[dict]]:
    """Columns and complete rows of a CSV results file. A torn last line (a killed run) is cut
    from the file, so that appends start clean; a row without one cell per column is left out."""
    path = Path(path)
    if not path.exists():
        return [], []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        path.write_text(text)
    lines = list(csv.reader(io.StringIO(text)))
    if not lines:
        return [], []
    columns = lines[0]
    return columns, [dict(zip(columns, cells)) for cells in lines[1:] if len(cells) == len(columns)]


class _AppendOnly:
    """An append-only CSV with a fixed header; every append is flushed and synced to disk."""

    def __init__(self, path: Path, columns):
        self.columns = list(columns)
        new = not path.exists() or path.stat().st_size == 0
        self._f = open(path, "a", newline="")
        if new:
            self.append({c: c for c in self.columns})

    def append(self, row: dict) -> None:
        self._f.write(_line(self.columns, row))
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


class CsvFile:
    """``folder/results.csv`` in ``columns`` (a record's fields by name), keyed by the
    ``trial`` column (an integer), with ``folder/timing.csv`` alongside."""

    def __init__(self, folder: Path, columns: list[str]):
        self.folder = Path(folder)
        self.results = self.folder / RESULTS
        self.columns = list(columns)
        self._files = ()

    def recorded(self, trials: Iterable[Trial]) -> dict[str, dict]:
        keys = {t.key for t in trials}
        _, rows = read_rows(self.results)
        return {r["trial"]: r for r in rows if r["trial"] in keys}

    def open(self) -> None:
        self._files = (_AppendOnly(self.results, self.columns), _AppendOnly(self.folder / TIMING, TIMING_COLUMNS))

    def put(self, done: Done) -> None:
        rec = done.record
        error = (rec.get("error") or "").replace("\n", " ")[:MAX_CSV_ERROR]
        results, timing = self._files
        results.append({**rec, "error": error})
        timing.append(dict(trial=rec["trial"], wall_time_s=rec.get("wall_time_s"),
                           real_time_factor=rec.get("real_time_factor"), trial_wall_s=done.wall_s,
                           worker=done.worker))

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = ()

    def finish(self, trials: int) -> list[dict]:
        """Rewrites results.csv in trial order once it holds all ``trials``; returns its rows."""
        columns, rows = read_rows(self.results)
        if len({r["trial"] for r in rows}) < trials:
            return rows
        rows.sort(key=lambda r: int(r["trial"]))
        tmp = self.results.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(columns)
            for r in rows:
                w.writerow([r.get(c, "") for c in columns])
        os.replace(tmp, self.results)
        return rows
