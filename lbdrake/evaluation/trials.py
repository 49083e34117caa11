"""The trial engine of ``lbdrake reproduce`` and ``lbdrake sweep``: one trial, where its record
goes, and where it runs.

A ``Trial`` is a scenario file, a scenario in it and YAML overrides applied in order, plus the
fields that lead its record (what the trial is: its plan's key, seed, sampled values, ...).
``run_trial`` builds the trial's own diagram in this process, simulates it and returns its
record: those fields, ``status`` and every outcome field, or the error it raised (recorded with
the trial: the run goes on). Drake systems never leave the process that built them; only trials
and records travel.

Records go to a result store, both resumable (a killed run, started again, runs only what is
missing) and both checked when read back (``check``: the records that count, and those that do
not, each with where it is and why, for the caller to report):

- ``JsonFolder``: one file per trial, ``<root>/<trial key>.json``, written atomically. Only a
  file that parses, says ``status: ok``, carries its trial's header and whose outcome fields have
  their types counts: a trial recorded with an error runs again, and so does one whose file is
  torn or garbled (reported).
- ``CsvFile``: ``results.csv`` with fixed columns, one row appended (flushed and synced) per
  finished trial, and ``timing.csv`` for the wall-clock times that differ from run to run. A row
  counts, a trial recorded with an error too, when it has one cell per column, its cells parse
  as their columns' types, its status and error agree, its trial is one of the plan's and its
  seed and sampled values are that trial's; any other row (torn, garbled, of another trial) is
  reported with its line number and its trial runs again. ``finish`` rewrites the file in trial
  order with only the rows that count (atomically) once every trial is in, so a
  killed-and-resumed run ends with the same file as an uninterrupted one. Readers never write
  (``read_rows``, ``check_rows``); only a run about to append cuts a torn last line.

Trials run on an executor, each yielding the trials as they complete: ``InProcess`` (one after
the other, here), ``ProcessPool`` (local worker processes) or ``DaskCluster`` (a local Dask
cluster, or an existing scheduler). Every worker runs one trial at a time with the same
settings, ``worker_env()``: one ray-cast thread (``LBDRAKE_RAYCAST_THREADS``, read by
``lbdrake/geometry/scene_raycaster.py`` when it is imported) and one OpenMP thread, so that
workers sharing a machine do not fight over its cores. Ray casting is per ray, so the thread
count never changes a result. Each worker also keeps the memory its trials free for their next
allocations (``reuse_freed_memory``: Dask's nannies start workers with a glibc setting that
faults every image's pages in afresh, 18 % of a sensor-stack worker's CPU time). The workers of
an external Dask cluster are started by their owner: give them these variables (and
``--nthreads 1``).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses as dc
import functools
import io
import json
import math
import multiprocessing as mp
import os
import re
import time
import traceback
import typing
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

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
    key: str  # unique within its store (JsonFolder: the file's path under root)
    file: str
    scenario: str
    overrides: tuple[str, ...]
    header: dict  # the fields that lead the record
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
        result.built.release()  # a worker runs hundreds of trials: free this one's diagram
    except Exception as e:  # recorded with the trial; the run goes on
        record.update(status="error", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=4))
    return record


@dc.dataclass
class Done:
    """A finished trial: its record, the worker that ran it, that worker's process and its wall
    time there (build and simulation; None when the worker died)."""

    trial: Trial
    record: dict
    worker: str | None = None
    wall_s: float | None = None
    pid: int | None = None


def failed(trial: Trial, error: BaseException) -> Done:
    """The record of a trial whose worker died running it."""
    return Done(trial, dict(trial.header, status="error", error=f"worker: {type(error).__name__}: {error}"))


def _work(trial: Trial) -> Done:
    t0 = time.perf_counter()
    record = run_trial(trial)
    return Done(trial, record, _worker_name(), time.perf_counter() - t0, os.getpid())


def _work_in_dask(trial: Trial, env: dict) -> Done:
    # Workers of an external cluster may not have been started with the settings; a fresh one
    # takes them here, before its first trial loads Open3D and the ray caster.
    for k, v in env.items():
        os.environ.setdefault(k, v)
    reuse_freed_memory()
    return _work(trial)


# glibc's malloc thresholds in a trial worker: the values its own dynamic thresholds grow to on
# 64-bit Linux (DEFAULT_MMAP_THRESHOLD_MAX, and twice it for the trim).
MMAP_THRESHOLD_BYTES = 32 << 20
TRIM_THRESHOLD_BYTES = 64 << 20
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt's parameter numbers (malloc.h)


@functools.cache
def reuse_freed_memory() -> bool:
    """Lets this worker process keep the memory its trials free for their next allocations
    instead of handing it back to the kernel at once (once per process; True where glibc took
    the settings, False where there is no glibc).

    Dask's nanny starts every worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (its
    ``distributed.nanny.pre-spawn-environ``, to give memory back eagerly). Setting any threshold
    turns off glibc's dynamic thresholds, so the mmap threshold stays at its starting 128 KiB:
    every array above it (an image, a scan, a depth map) is then mapped and unmapped afresh and
    its pages faulted in again, on every frame.
    Measured on a sensor-stack trial of make sweep-sensors: 1.3 million page faults and 1.7-2 s
    of kernel time a trial with that setting, 130,000 and 0.3 s with glibc's defaults, 10,000
    and 0.1 s with these thresholds (the peak memory the same). Results do not depend on it:
    allocation is not arithmetic (the sweep rows are identical either way)."""
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # no mallopt (macOS): nothing to tune (musl's returns 0)
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES))


def _worker_name() -> str:
    try:
        from distributed import get_worker

        return get_worker().name
    except Exception:  # not in a Dask worker (or no distributed installed)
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
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=mp.get_context("spawn"), initializer=reuse_freed_memory
        )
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
            except Exception as e:  # the worker itself died
                yield failed(futures[fut], e)


# How long --scheduler is tried before it is reported unreachable.
SCHEDULER_CONNECT_TIMEOUT = "5s"
# A local worker's memory limit: its share of 80 % of the machine's memory; its nanny restarts
# it at 95 % of that.
WORKER_MEMORY_SHARE = 0.8
WORKER_MEMORY_TERMINATE = 0.95


def worker_memory_limit(workers: int) -> int:
    import psutil

    return int(WORKER_MEMORY_SHARE * psutil.virtual_memory().total / max(workers, 1))


class DaskCluster:
    """Runs the trials on Dask: on the scheduler at ``scheduler``, else on a local cluster of
    ``workers`` single-threaded processes started with ``worker_env()``. Entering connects (a
    ScenarioError when the scheduler cannot be reached); leaving closes what it started."""

    def __init__(self, scheduler: str | None = None, workers: int = 2):
        self.scheduler, self.workers = scheduler, workers
        self.client = self.cluster = None

    def __enter__(self):
        import dask
        from distributed import Client, LocalCluster

        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=SCHEDULER_CONNECT_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as e:
                raise ScenarioError(
                    f"--scheduler: cannot reach the Dask scheduler at '{self.scheduler}' ({e})"
                ) from None
            return self
        if self.workers <= 0:
            raise ScenarioError(f"--workers: must be > 0, got {self.workers}")
        # Each worker process grows with the trials it runs (the native memory of the renderers
        # and ray-casting scenes of each diagram is not all given back, ~20 MB a sensor-stack
        # trial): its nanny restarts it at the memory limit, and the trial it was running is
        # run again on a fresh worker. No spilling or pausing: a trial's memory is its own. (Each
        # nanny keeps the config it was made with, for every restart of its worker.)
        memory = {
            "distributed.worker.memory.target": False,
            "distributed.worker.memory.spill": False,
            "distributed.worker.memory.pause": False,
            "distributed.worker.memory.terminate": WORKER_MEMORY_TERMINATE,
            # Nobody reads the dashboard's statistical profile of a sweep; it samples every
            # thread's stack every 10 ms (~2 % of a sensor trial, within the machine's noise).
            "distributed.worker.profile.enabled": False,
        }
        # The scheduler's HTTP endpoint (health, metrics) on a free loopback port: with the
        # dashboard off it would take 8787, which a second sweep on the machine then warns about.
        with dask.config.set(memory):
            self.cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address="127.0.0.1:0",
                silence_logs=40,
                env=worker_env(),
                memory_limit=worker_memory_limit(self.workers),
            )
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
        futures = [
            self.client.submit(_work_in_dask, trial, env, key=f"lbdrake-trial-{n}-{stamp}", pure=False)
            for n, trial in enumerate(trials)
        ]
        trial_of = {f.key: trial for f, trial in zip(futures, trials)}
        for fut in as_completed(futures):
            try:
                done = fut.result()
            except Exception as e:  # the worker died running it (retried by Dask first)
                done = failed(trial_of[fut.key], e)
            fut.release()
            yield done


def run_pending(todo: list[Trial], store, executor, on_done: Callable[[Done], None] = lambda done: None) -> int:
    """Runs ``todo`` on the entered ``executor``; each record goes to ``store`` as it arrives.
    Returns how many times a worker was restarted (``worker_restarts``)."""
    processes: dict[str, set[int]] = {}
    store.open()
    try:
        for done in executor.run(todo):
            store.put(done)
            if done.worker is not None and done.pid is not None:
                processes.setdefault(done.worker, set()).add(done.pid)
            on_done(done)
    finally:
        store.close()
    return worker_restarts(processes)


def worker_restarts(processes: dict[str, set[int]]) -> int:
    """Restarts seen, from the processes each named worker ran its trials in: a Dask worker whose
    process died or passed its memory limit is restarted by its nanny under the same name, in a
    new process, and the trial it was running runs again. (Seen from finished trials: a worker
    restarted before it finished one more is not counted.)"""
    return sum(len(pids) - 1 for pids in processes.values())


def restarts_line(restarts: int) -> str | None:
    """The run's report of its worker restarts (None: there were none)."""
    if not restarts:
        return None
    return (
        f"{restarts} worker restart{'s' if restarts > 1 else ''} (a worker that ran on in a new process under "
        "its name: a Dask nanny restarts a worker whose process died or passed its memory limit, and the trial "
        "it was running runs again; the rows do not depend on it, the time spent on that trial is lost)"
    )


def run_into_folder(
    trials: list[Trial], out: Path, executor, progress: Callable[[str], None], describe: Callable[[Done], str]
) -> list[dict]:
    """Runs the trials not yet recorded in the JSON folder ``out`` on ``executor`` (resume) and
    returns every record, in the trials' order; ``describe`` gives each finished trial's line. A
    trial file that holds no record of its trial is reported (one line) and runs again."""
    store = JsonFolder(out)
    records, bad = store.check(trials)
    for b in bad:
        progress(f"{b}: runs again")
    todo = [t for t in trials if t.key not in records]
    n = executor.workers
    progress(
        f"{len(trials)} trials: {len(trials) - len(todo)} already on disk, {len(todo)} to run "
        f"on {n} worker{'s' if n > 1 else ''}"
    )
    count = 0

    def finished(done):
        nonlocal count
        count += 1
        records[done.trial.key] = done.record
        progress(f"  [{count}/{len(todo)}] {describe(done)}")

    if todo:
        with executor:
            line = restarts_line(run_pending(todo, store, executor, finished))
        if line:
            progress(line)
    return [records[t.key] for t in trials if t.key in records]


# ---------------------------------------------------------------------------------------------
# Result stores: recorded(trials) -> the records that need not run again, by trial key;
# open(); put(done); close().


@dc.dataclass(frozen=True)
class BadRecord:
    """A stored record that does not count: where it is (a file, and a CSV row's line), why, and
    its trial's key when that could be read."""

    where: str
    reason: str
    trial: str | None = None

    def __str__(self) -> str:
        return f"{self.where}: {self.reason}"


def record_types() -> dict[str, tuple[type, bool]]:
    """Each outcome field's type and whether it may be missing (None), from ``Outcome``."""
    from lbdrake.sim.outcome import Outcome

    out = {}
    for name, hint in typing.get_type_hints(Outcome).items():
        args = typing.get_args(hint)
        base = next(a for a in args if a is not type(None)) if args else hint
        out[name] = (typing.get_origin(base) or base, type(None) in args)
    return out


def _value_ok(v, kind: type, optional: bool) -> bool:
    """A JSON value of a record field of this type (floats may be None: non-finite ones are)."""
    if v is None:
        return optional or kind is float
    if kind is float:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if kind is int:
        return isinstance(v, int) and not isinstance(v, bool)
    return isinstance(v, kind) if kind in (bool, str, list, dict) else True


def _json_problem(rec, header: dict, types: dict) -> str | None:
    """Why a parsed JSON trial file does not hold its trial's record (None: it does)."""
    if not isinstance(rec, dict):
        return f"a JSON {type(rec).__name__}, not a record"
    if rec.get("status") not in ("ok", "error"):
        return f"status {rec.get('status')!r} is neither 'ok' nor 'error'"
    for c, v in header.items():
        if json.dumps(rec.get(c), sort_keys=True) != json.dumps(v, sort_keys=True):
            return f"field '{c}' is {rec.get(c)!r}, the trial's is {v!r}"
    for c, (kind, optional) in types.items():
        if c in rec and not _value_ok(rec[c], kind, optional):
            return f"field '{c}': {rec[c]!r} is not a {kind.__name__}"
    return None


class JsonFolder:
    """One JSON file per trial, ``root/<trial key>.json``; ``types``: a record field's type and
    whether it may be None (default: the outcome's fields)."""

    def __init__(self, root: Path, types: dict | None = None):
        self.root = Path(root)
        self.types = record_types() if types is None else types

    def path(self, trial: Trial) -> Path:
        return self.root / f"{trial.key}.json"

    def check(self, trials: Iterable[Trial]) -> tuple[dict[str, dict], list[BadRecord]]:
        """The records that need not run again, by trial key, and the files that hold no record
        of their trial (torn, garbled, another trial's). A missing file or a trial recorded with
        an error is neither: it runs again."""
        out, bad = {}, []
        for trial in trials:
            path = self.path(trial)
            try:
                rec = json.loads(path.read_bytes())
            except FileNotFoundError:
                continue
            except (OSError, ValueError) as e:  # torn by a killed run, garbled, not UTF-8
                bad.append(BadRecord(str(path), f"not a JSON record ({type(e).__name__}: {e})", trial.key))
                continue
            why = _json_problem(rec, json.loads(json.dumps(trial.header)), self.types)
            if why is not None:
                bad.append(BadRecord(str(path), why, trial.key))
            elif rec["status"] == "ok":
                out[trial.key] = rec
        return out, bad

    def recorded(self, trials: Iterable[Trial]) -> dict[str, dict]:
        return self.check(trials)[0]

    def open(self) -> None:
        pass

    def put(self, done: Done) -> None:
        path = self.path(done.trial)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(done.record, indent=1) + "\n")
        os.replace(tmp, path)  # atomic: a killed run never leaves half a file

    def close(self) -> None:
        pass


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    # One row per line: readers split the file at its line ends.
    return str(v).replace("\r", " ").replace("\n", " ")


def _line(columns, row) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row.get(c)) for c in columns])
    return buf.getvalue()


def _split_lines(path: Path) -> tuple[list[tuple[int, list[str] | str]], int | None]:
    """A CSV file's complete lines, numbered from 1, each with its cells or why it has none (not
    UTF-8, not CSV); and the number of a torn last line (no end of line), if there is one. One
    row per line (no cell holds a line end), so one garbled line cannot swallow the next."""
    lines = Path(path).read_bytes().split(b"\n")
    tail = lines.pop()
    out = []
    for n, raw in enumerate(lines, 1):
        try:
            out.append((n, next(csv.reader([raw.decode()]), [])))
        except UnicodeDecodeError:
            out.append((n, "not UTF-8 text"))
        except csv.Error as e:
            out.append((n, f"not a CSV row ({e})"))
    return out, (len(lines) + 1 if tail else None)


def read_rows(path: Path) -> tuple[list[str], list[dict]]:
    """Columns and complete rows (one cell per column) of a CSV file; a torn last line (a killed
    run) is left out. Reads only: the file is never changed."""
    path = Path(path)
    if not path.exists():
        return [], []
    lines, _ = _split_lines(path)
    if not lines or isinstance(lines[0][1], str):
        return [], []
    columns = lines[0][1]
    return columns, [
        dict(zip(columns, cells)) for _, cells in lines[1:] if isinstance(cells, list) and len(cells) == len(columns)
    ]


_INT = re.compile(r"-?[0-9]+")
_TRIAL = re.compile(r"0|[1-9][0-9]*")


def _cell_ok(value: str, kind: type) -> bool:
    """A CSV cell of a column of this type (empty: no value)."""
    if value == "" or kind not in (bool, int, float):
        return True
    if kind is bool:
        return value in ("true", "false")
    if kind is int:
        return bool(_INT.fullmatch(value))
    try:
        return math.isfinite(float(value))
    except ValueError:
        return False


def _row_problem(row: dict, types: dict, header: dict | None) -> str | None:
    """Why a row with one cell per column does not count (None: it does). ``header``: the cells
    its trial must carry (None: not checked)."""
    status, error = row.get("status"), row.get("error", "")
    if status not in ("ok", "error"):
        return f"status {status!r} is neither 'ok' nor 'error'"
    if (status == "ok") == bool(error):
        return f"status {status!r} with {'an' if error else 'no'} error"
    for c, (kind, optional) in types.items():
        v = row.get(c, "")
        if not _cell_ok(v, kind):
            return f"field '{c}': {v!r} is not a {kind.__name__}"
        # An ok trial always has its flags: an empty one would count as false.
        if v == "" and kind is bool and not optional and status == "ok" and c in row:
            return f"field '{c}' is empty"
    for c, v in (header or {}).items():
        if c in row and row[c] != _cell(v):
            return f"field '{c}' is {row[c]!r}, trial {row['trial']}'s is {_cell(v)!r}"
    return None


def check_rows(
    path: Path, header_of: Callable[[str], dict | None] | None = None, types: dict | None = None
) -> tuple[dict[str, dict], list[BadRecord]]:
    """The rows of a CSV results file that count, by trial key, and the lines that do not. A row
    counts when it has one cell per column, its cells parse as ``types`` (column -> (type, may
    be empty)), its status and error agree, its trial is an index that ``header_of`` knows (None:
    any index), its cells of that trial's header are the header's (its seed, its sampled values),
    and no earlier row counted for that trial. Reads only."""
    path = Path(path)
    if not path.exists():
        return {}, []
    lines, torn = _split_lines(path)
    good, bad, first = {}, [], {}
    if lines and isinstance(lines[0][1], str):
        return {}, [BadRecord(f"{path} line 1", f"the header is {lines[0][1]}")]
    columns = lines[0][1] if lines else []
    for n, cells in lines[1:]:
        key, why = None, cells if isinstance(cells, str) else None
        if why is None and len(cells) != len(columns):
            why = f"{len(cells)} cells, {len(columns)} columns"
        elif why is None:
            row = dict(zip(columns, cells))
            key = row.get("trial", "")
            header = header_of(key) if header_of is not None and _TRIAL.fullmatch(key) else None
            if not _TRIAL.fullmatch(key) or (header_of is not None and header is None):
                key, why = None, f"trial {row.get('trial')!r} is not a trial of this plan"
            elif key in first:
                why = f"trial {key} again (it counts on line {first[key]})"
            else:
                why = _row_problem(row, types or {}, header)
        if why is None:
            first[key], good[key] = n, row
        else:
            bad.append(BadRecord(f"{path} line {n}", why, key))
    if torn:
        bad.append(BadRecord(f"{path} line {torn}", "torn (no line end: the run was stopped writing it)"))
    return good, bad


def _cut_torn_tail(path: Path) -> None:
    """Cuts a torn last line (a killed run) from the file, so that appends start on a line."""
    if not path.exists():
        return
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        with open(path, "r+b") as f:
            f.truncate(data.rfind(b"\n") + 1)


class _AppendOnly:
    """An append-only CSV with a fixed header; every append is flushed and synced to disk."""

    def __init__(self, path: Path, columns):
        self.columns = list(columns)
        _cut_torn_tail(path)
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
    ``trial`` column (an integer), with ``folder/timing.csv`` alongside. ``types``: a column's
    type and whether it may be empty, checked on every row read back; ``header_of``: by trial key,
    the header its row must carry, for any key of the plan (default: the trials being checked)."""

    def __init__(
        self,
        folder: Path,
        columns: list[str],
        types: dict | None = None,
        header_of: Callable[[str], dict | None] | None = None,
    ):
        self.folder = Path(folder)
        self.results = self.folder / RESULTS
        self.columns = list(columns)
        self.types = types or {}
        self.header_of = header_of
        self._files = ()

    def _check(self, trials: list[Trial]) -> tuple[dict[str, dict], list[BadRecord]]:
        header_of = self.header_of or {t.key: t.header for t in trials}.get
        return check_rows(self.results, header_of, self.types)

    def check(self, trials: Iterable[Trial]) -> tuple[dict[str, dict], list[BadRecord]]:
        """The rows of ``trials`` that need not run again, by trial key, and the lines that do
        not count (reported by the caller; their trials run again). Cuts a torn last line."""
        trials = list(trials)
        _cut_torn_tail(self.results)
        good, bad = self._check(trials)
        keys = {t.key for t in trials}
        return {k: r for k, r in good.items() if k in keys}, bad

    def recorded(self, trials: Iterable[Trial]) -> dict[str, dict]:
        return self.check(trials)[0]

    def open(self) -> None:
        self._files = (_AppendOnly(self.results, self.columns), _AppendOnly(self.folder / TIMING, TIMING_COLUMNS))

    def put(self, done: Done) -> None:
        rec = done.record
        error = (rec.get("error") or "").replace("\n", " ")[:MAX_CSV_ERROR]
        results, timing = self._files
        results.append({**rec, "error": error})
        timing.append(
            dict(
                trial=rec["trial"],
                wall_time_s=rec.get("wall_time_s"),
                real_time_factor=rec.get("real_time_factor"),
                trial_wall_s=done.wall_s,
                worker=done.worker,
            )
        )

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = ()

    def finish(self, trials: Iterable[Trial]) -> list[dict]:
        """Rewrites results.csv in trial order, with only the rows that count, once every one of
        ``trials`` has one; returns those rows."""
        trials = list(trials)
        good, _ = self._check(trials)
        rows = sorted(good.values(), key=lambda r: int(r["trial"]))
        if not all(t.key in good for t in trials):
            return rows
        tmp = self.results.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="") as f:
            f.write(_line(self.columns, {c: c for c in self.columns}))
            w = csv.writer(f, lineterminator="\n")
            for r in rows:
                w.writerow([r.get(c, "") for c in self.columns])
        os.replace(tmp, self.results)
        return rows
