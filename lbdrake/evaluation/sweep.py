"""Monte Carlo sweeps on Dask distributed: sampled overrides per trial, resumable CSV results.

    lbdrake sweep diagrams/blind_corner.yaml --scenario condition_3 \\
        --vary 'agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)' --vary 'policy=choice(onboard, connected)' \\
        --trials 1000 --workers 2 --out out/sweep

Each trial builds its own diagram, in a Dask worker process, from the scenario file plus the
fixed ``--set`` overrides, its sampled ``--vary`` values and its own seed (Drake systems are never
shipped between processes: only the trial's plan is). Trial ``i`` draws its values from
``numpy.random.default_rng([sweep seed, i])`` and runs with scenario seed ``sweep seed + i``, so
its row does not depend on which worker ran it or in which order.

Results are never lost: each finished trial is appended to ``results.csv`` (flushed and synced)
as it completes, a trial that raises is recorded with its error, ``--resume`` skips every
recorded trial, and when all trials are in, the file is rewritten in trial order (atomically),
so a killed-and-resumed sweep ends with the same file as an uninterrupted one. Wall-clock
timings, which differ from run to run, go to ``timing.csv``.
"""

from __future__ import annotations

import csv
import dataclasses as dc
import io
import json
import math
import os
import platform
import re
import time
import traceback
from pathlib import Path

import numpy as np
import yaml

from lbdrake.errors import ScenarioError
from lbdrake.scenario import apply_override, load_scenario, validate_scenario

RESULTS = "results.csv"
TIMING = "timing.csv"
SETTINGS = "sweep.json"
# Outcome fields in every row (the Outcome dataclass minus wall-clock timing).
TIMING_FIELDS = ("wall_time_s", "real_time_factor")


def outcome_fields() -> list[str]:
    from lbdrake.sim.runner import Outcome
    # "seed" is the row's own column (the trial's scenario seed).
    return [f.name for f in dc.fields(Outcome) if f.name not in TIMING_FIELDS + ("seed",)]


# ---------------------------------------------------------------------------------------------
# Distributions


@dc.dataclass(frozen=True)
class Distribution:
    """``uniform(a, b)``, ``normal(mean, sd[, lo, hi])`` (clipped), ``randint(a, b)``
    (inclusive), ``choice(v1, v2, ...)`` or a constant (any YAML value)."""

    kind: str
    args: tuple
    text: str

    def sample(self, rng: np.random.Generator):
        a = self.args
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "normal":
            v = float(rng.normal(a[0], a[1]))
            return float(np.clip(v, a[2], a[3])) if len(a) == 4 else v
        if self.kind == "randint":
            return int(rng.integers(a[0], a[1] + 1))
        if self.kind == "choice":
            return a[int(rng.integers(len(a)))]
        return a[0]

    def extremes(self) -> list:
        """Values that bound what sample() can return (checked against the scenario up front)."""
        a = self.args
        if self.kind in ("uniform", "randint"):
            return [a[0], a[1]]
        if self.kind == "normal":
            return [a[2], a[3]] if len(a) == 4 else [a[0]]
        return list(a)


_CALL = re.compile(r"^\s*(uniform|normal|randint|choice)\s*\((.*)\)\s*$")


def parse_distribution(text: str, where: str) -> Distribution:
    m = _CALL.match(text)
    if not m:
        if re.match(r"^\s*\w+\s*\(", text):
            raise ScenarioError(f"{where}: unknown distribution '{text}' "
                                f"(uniform(a, b), normal(mean, sd[, lo, hi]), randint(a, b), choice(v1, v2, ...))")
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            raise ScenarioError(f"{where}: cannot parse '{text}' as a distribution or a YAML value") from None
        return Distribution("constant", (value,), text)
    kind, body = m.group(1), m.group(2)
    try:
        args = tuple(yaml.safe_load(f"[{body}]"))
    except yaml.YAMLError:
        raise ScenarioError(f"{where}: cannot parse the arguments of '{text}'") from None
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in args)
    if kind == "uniform" and not (len(args) == 2 and numeric and args[0] < args[1]):
        raise ScenarioError(f"{where}: uniform(a, b) needs two numbers a < b, got '{text}'")
    if kind == "normal" and not (len(args) in (2, 4) and numeric and args[1] >= 0
                                 and (len(args) == 2 or args[2] < args[3])):
        raise ScenarioError(f"{where}: normal(mean, sd[, lo, hi]) needs sd >= 0 and lo < hi, got '{text}'")
    if kind == "randint" and not (len(args) == 2 and all(isinstance(x, int) for x in args) and args[0] <= args[1]):
        raise ScenarioError(f"{where}: randint(a, b) needs two integers a <= b, got '{text}'")
    if kind == "choice" and not args:
        raise ScenarioError(f"{where}: choice() needs at least one value")
    return Distribution(kind, args, text)


def parse_vary(items: list[str]) -> dict[str, Distribution]:
    out = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"--vary '{item}': expected 'key=distribution'")
        key, text = item.split("=", 1)
        key = key.strip()
        if key in out:
            raise ScenarioError(f"--vary '{item}': '{key}' is varied twice")
        out[key] = parse_distribution(text, f"--vary '{item}'")
    return out


# ---------------------------------------------------------------------------------------------
# Plan


@dc.dataclass(frozen=True)
class SweepPlan:
    file: str
    scenario: str
    sets: tuple[str, ...]
    vary: dict
    trials: int
    seed: int

    def trial_overrides(self, i: int) -> tuple[tuple[str, ...], dict]:
        rng = np.random.default_rng([self.seed, i])
        values = {k: d.sample(rng) for k, d in self.vary.items()}
        overrides = self.sets + tuple(_override(k, v) for k, v in values.items()) + (f"seed: {self.seed + i}",)
        return overrides, values

    def settings(self) -> dict:
        return dict(file=self.file, scenario=self.scenario, sets=list(self.sets),
                    vary={k: d.text for k, d in self.vary.items()}, seed=self.seed)


def _override(key: str, value) -> str:
    return yaml.safe_dump({key: value}, default_flow_style=True, width=10 ** 6).strip()[1:-1]


def check_plan(plan: SweepPlan) -> None:
    """Every --vary key exists and accepts its distribution's values; raises ScenarioError naming
    the key before any trial runs."""
    if plan.trials <= 0:
        raise ScenarioError(f"--trials: must be > 0, got {plan.trials}")
    base = load_scenario(plan.file, plan.scenario, plan.sets)
    where = f"{plan.file}: scenario '{plan.scenario}'"
    for key, dist in plan.vary.items():
        for v in dist.extremes():
            s = apply_override(base, _override(key, v), where=f"{where}: --vary '{key}={dist.text}'")
            validate_scenario(s, where=f"{where}: --vary '{key}={dist.text}' (value {v!r})")
    # And the first trial as it will run.
    overrides, _ = plan.trial_overrides(0)
    load_scenario(plan.file, plan.scenario, overrides)


# ---------------------------------------------------------------------------------------------
# One trial (runs in a worker)


def run_sweep_trial(payload: dict) -> dict:
    """payload: file, scenario, overrides, trial, values. Returns the row and the timing."""
    from lbdrake.sim.runner import simulate

    row = dict(trial=payload["trial"], status="ok", error="", seed=payload["seed"])
    row.update({f"vary:{k}": v for k, v in payload["values"].items()})
    timing = dict(trial=payload["trial"], wall_time_s=None, real_time_factor=None, worker=_worker_name())
    t0 = time.perf_counter()
    try:
        scenario = load_scenario(payload["file"], payload["scenario"], payload["overrides"])
        outcome = simulate(scenario, name=payload["scenario"]).outcome.to_json()
        row.update({k: outcome.get(k) for k in payload["fields"]})
        timing.update(wall_time_s=outcome["wall_time_s"], real_time_factor=outcome["real_time_factor"])
    except Exception as e:         # recorded in the row; the sweep goes on
        row.update(status="error", error=f"{type(e).__name__}: {e}".replace("\n", " ")[:500])
        timing["traceback"] = traceback.format_exc(limit=3)
    timing["trial_wall_s"] = time.perf_counter() - t0
    return dict(row=row, timing=timing)


def _worker_name() -> str:
    try:
        from distributed import get_worker
        return get_worker().name
    except Exception:
        return f"pid{os.getpid()}"


# ---------------------------------------------------------------------------------------------
# Results file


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
    """Columns and complete rows of a results file; a torn last line (a killed sweep) is dropped."""
    if not path.exists():
        return [], []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
        path.write_text(text)                # cut the torn line so appends start clean
    rows = list(csv.DictReader(io.StringIO(text)))
    columns = next(csv.reader(io.StringIO(text)), [])
    return columns, rows


class ResultsFile:
    """Append-only CSV with a fixed header; every append is flushed and synced to disk."""

    def __init__(self, path: Path, columns: list[str]):
        self.path = path
        self.columns = columns
        new = not path.exists() or path.stat().st_size == 0
        self._f = open(path, "a", newline="")
        if new:
            self._f.write(_line(columns, {c: c for c in columns}))
            self._sync()

    def append(self, row: dict) -> None:
        self._f.write(_line(self.columns, row))
        self._sync()

    def _sync(self):
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self):
        self._f.close()


def _rewrite_sorted(path: Path) -> None:
    columns, rows = read_rows(path)
    rows.sort(key=lambda r: int(r["trial"]))
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([r.get(c, "") for c in columns])
    os.replace(tmp, path)


def versions() -> dict:
    import importlib.metadata as md
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("lbdrake", "drake", "open3d-cpu", "opencv-python-headless", "numpy", "dask", "distributed"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


# ---------------------------------------------------------------------------------------------
# The sweep


def connect(scheduler: str | None, workers: int):
    """A Dask client: to the scheduler at ``scheduler``, else on a local cluster of ``workers``
    single-threaded processes. Raises ScenarioError when the scheduler cannot be reached."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="5s"), None
        except (OSError, TimeoutError, ValueError) as e:
            raise ScenarioError(f"--scheduler: cannot reach the Dask scheduler at '{scheduler}' ({e})") from None
    if workers <= 0:
        raise ScenarioError(f"--workers: must be > 0, got {workers}")
    # One core per worker: Open3D's ray casting would otherwise start a thread per core in
    # every worker and the workers would fight over the cores.
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=None, silence_logs=40,
                           env={"LBDRAKE_RAYCAST_THREADS": os.environ.get("LBDRAKE_RAYCAST_THREADS", "1"),
                                "OMP_NUM_THREADS": "1"})
    return Client(cluster), cluster


def sweep(plan: SweepPlan, out: Path, workers: int = 2, scheduler: str | None = None, resume: bool = False,
          progress: bool = True, log=print) -> Path:
    """Runs the sweep; returns the results file. Bad input raises ScenarioError before any trial."""
    vary_cols = [f"vary:{k}" for k in plan.vary]
    columns = ["trial", "status", "error", "seed", *vary_cols, *outcome_fields()]
    out = Path(out)
    results = out / RESULTS
    settings_path = out / SETTINGS
    check_plan(plan)
    done: set[int] = set()
    earlier_runs = []
    if results.exists() and results.stat().st_size > 0:
        if not resume:
            raise ScenarioError(f"--out: {out} already holds a sweep ({RESULTS}); pass --resume to continue it "
                                f"or choose another folder")
        old = json.loads(settings_path.read_text()) if settings_path.exists() else {}
        if old.get("plan") != plan.settings():
            raise ScenarioError(f"--resume: {out} holds a different sweep (file, scenario, --set, --vary or --seed "
                                f"differ: {old.get('plan')})")
        cols, rows = read_rows(results)
        if cols != columns:
            raise ScenarioError(f"--resume: {results} has other columns than this sweep writes")
        done = {int(r["trial"]) for r in rows}
        earlier_runs = old.get("runs", [])
    todo = [i for i in range(plan.trials) if i not in done]
    # Connect before touching the folder: an unreachable scheduler leaves nothing behind.
    client = cluster = None
    if todo:
        client, cluster = connect(scheduler, workers)
    out.mkdir(parents=True, exist_ok=True)
    # One record per invocation: a resumed sweep keeps the record of the runs before it.
    this_run = dict(workers=workers, scheduler=scheduler, versions=versions(),
                    started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), trials_on_disk=len(done))
    settings = dict(plan=plan.settings(), trials=plan.trials, runs=earlier_runs + [this_run])
    settings_path.write_text(json.dumps(settings, indent=1) + "\n")
    log(f"sweep {plan.file} / {plan.scenario}: {plan.trials} trials, {len(done)} on disk, {len(todo)} to run")
    fields = outcome_fields()
    writer = ResultsFile(results, columns)
    timing = ResultsFile(out / TIMING, ["trial", "wall_time_s", "real_time_factor", "trial_wall_s", "worker"])
    t0 = time.perf_counter()
    try:
        if todo:
            from distributed import as_completed
            try:
                futures = []
                for i in todo:
                    overrides, values = plan.trial_overrides(i)
                    payload = dict(file=plan.file, scenario=plan.scenario, overrides=list(overrides), trial=i,
                                   seed=plan.seed + i, values=values, fields=fields)
                    futures.append(client.submit(run_sweep_trial, payload, key=f"lbdrake-trial-{i}-{time.time_ns()}",
                                                 pure=False))
                trial_of = {f.key: int(f.key.split("-")[2]) for f in futures}
                bar = _progress_bar(len(futures), progress)
                for fut in as_completed(futures):
                    try:
                        rec = fut.result()
                    except Exception as e:       # the worker died running it (retried by Dask first)
                        i = trial_of[fut.key]
                        rec = dict(row=dict(trial=i, status="error", error=f"worker: {type(e).__name__}: {e}",
                                            seed=plan.seed + i), timing=dict(trial=i))
                    writer.append(rec["row"])
                    timing.append(rec["timing"])
                    bar.update(1)
                    fut.release()
                bar.close()
            finally:
                client.close()
                if cluster is not None:
                    cluster.close()
    finally:
        writer.close()
        timing.close()
    _, rows = read_rows(results)
    if len({int(r["trial"]) for r in rows}) >= plan.trials:
        _rewrite_sorted(results)
    wall = time.perf_counter() - t0
    this_run.update(finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"), wall_time_s=wall, trials_run=len(todo))
    settings_path.write_text(json.dumps(settings, indent=1) + "\n")
    errors = sum(r["status"] != "ok" for r in rows)
    log(f"{len(todo)} trials in {wall:.1f} s ({len(todo) / max(wall, 1e-9):.2f} trials/s); {errors} recorded with "
        f"an error; results in {results}")
    return results


def _progress_bar(total: int, enabled: bool):
    from tqdm import tqdm
    return tqdm(total=total, disable=not enabled, unit="trial", smoothing=0.1)
