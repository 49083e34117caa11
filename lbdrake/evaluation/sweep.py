"""Monte Carlo sweeps: sampled overrides per trial, run on Dask distributed, resumable CSV results.

    lbdrake sweep diagrams/blind_corner.yaml --scenario condition_3 \\
        --vary 'agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)' --vary 'policy=choice(onboard, connected)' \\
        --trials 1000 --workers 2 --out out/sweep

This module holds the plan (the ``--vary`` distributions and the overrides of each trial); the
trials run on the trial engine (``lbdrake/evaluation/trials.py``). Each trial builds its own
diagram, in a Dask worker process, from the scenario file plus the fixed ``--set`` overrides, its
sampled ``--vary`` values and its own seed (Drake systems are never shipped between processes:
only the trial's plan is). Trial ``i`` draws its values from
``numpy.random.default_rng([sweep seed, i])`` and runs with scenario seed ``sweep seed + i`` (or
its sampled one under ``--vary 'seed=...'``), so its row does not depend on which worker ran it or
in which order.

Results are never lost: each finished trial is appended to ``results.csv`` (flushed and synced)
as it completes, a trial that raises is recorded with its error, ``--resume`` skips every
recorded trial, and when all trials are in, the file is rewritten in trial order (atomically),
so a killed-and-resumed sweep ends with the same file as an uninterrupted one. Results cannot
lie either: a row read back counts only when its cells parse as their types and its trial's
seed and sampled values are the plan's for that trial (the plan is rebuilt from ``sweep.json``);
any other row (torn by a killed sweep, garbled) is reported with its line number, runs again on
``--resume``, is left out of the rewritten file and is never counted by ``lbdrake report``.
Wall-clock timings, which differ from run to run, go to ``timing.csv``.
"""

from __future__ import annotations

import contextlib
import dataclasses as dc
import json
import re
import time
from pathlib import Path

import numpy as np
import yaml

from lbdrake.errors import ScenarioError

# RESULTS, TIMING and read_rows are re-exported: the sweep folder's files and their reader.
from lbdrake.evaluation.trials import (  # noqa: F401
    RESULTS,
    TIMING,
    BadRecord,
    CsvFile,
    DaskCluster,
    Trial,
    check_rows,
    read_rows,
    record_types,
    restarts_line,
    run_pending,
)
from lbdrake.scenario import apply_override, load_scenario, load_yaml, validate_scenario
from lbdrake.sim.outcome import RECORD_FIELDS, TIMING_FIELDS, Outcome
from lbdrake.versions import source_hash, versions

SETTINGS = "sweep.json"


def outcome_fields() -> list[str]:
    """Outcome fields in every row: the Outcome dataclass minus wall-clock timing and the record
    lists; "seed" is the row's own column (the trial's scenario seed)."""
    return [f.name for f in dc.fields(Outcome) if f.name not in TIMING_FIELDS + RECORD_FIELDS + ("seed",)]


def row_types() -> dict:
    """Each typed column of results.csv: its type and whether it may be empty (the varied values
    are checked against the plan instead)."""
    types = record_types()
    return {"trial": (int, False), "seed": (int, False), **{f: types[f] for f in outcome_fields()}}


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
            raise ScenarioError(
                f"{where}: unknown distribution '{text}' "
                f"(uniform(a, b), normal(mean, sd[, lo, hi]), randint(a, b), choice(v1, v2, ...))"
            )
        try:
            value = load_yaml(text)
        except yaml.YAMLError:
            raise ScenarioError(f"{where}: cannot parse '{text}' as a distribution or a YAML value") from None
        return Distribution("constant", (value,), text)
    kind, body = m.group(1), m.group(2)
    try:
        args = tuple(load_yaml(f"[{body}]"))
    except yaml.YAMLError:
        raise ScenarioError(f"{where}: cannot parse the arguments of '{text}'") from None
    numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in args)
    if kind == "uniform" and not (len(args) == 2 and numeric and args[0] < args[1]):
        raise ScenarioError(f"{where}: uniform(a, b) needs two numbers a < b, got '{text}'")
    if kind == "normal" and not (
        len(args) in (2, 4) and numeric and args[1] >= 0 and (len(args) == 2 or args[2] < args[3])
    ):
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
        overrides = self.sets + tuple(_override(k, v) for k, v in values.items())
        return overrides + (f"seed: {self.trial_seed(i, values)}",), values

    def trial_seed(self, i: int, values: dict) -> int:
        """Trial ``i``'s scenario seed: sweep seed + i, unless the sweep varies the seed itself."""
        return values["seed"] if "seed" in values else self.seed + i

    def trial(self, i: int) -> Trial:
        """Trial ``i`` for the trial engine: stored as row ``i``, led by its seed and sampled values."""
        overrides, values = self.trial_overrides(i)
        header = dict(trial=i, seed=self.trial_seed(i, values), **{f"vary:{k}": v for k, v in values.items()})
        return Trial(str(i), self.file, self.scenario, overrides, header)

    def header(self, key: str) -> dict | None:
        """The header trial ``key``'s row must carry (for any index, also beyond ``trials``: a
        resumed sweep may have fewer); None when ``key`` is not a trial index."""
        return self.trial(int(key)).header if re.fullmatch(r"0|[1-9][0-9]*", key) else None

    def settings(self) -> dict:
        return dict(
            file=self.file,
            scenario=self.scenario,
            sets=list(self.sets),
            vary={k: d.text for k, d in self.vary.items()},
            seed=self.seed,
        )

    @staticmethod
    def of_settings(settings: dict, where: str) -> SweepPlan:
        """The plan a sweep.json records (its ``plan`` and ``trials``); a ScenarioError naming
        ``where`` when it holds none."""
        try:
            p = settings["plan"]
            vary = parse_vary([f"{k}={text}" for k, text in p["vary"].items()])
            return SweepPlan(
                str(p["file"]), str(p["scenario"]), tuple(p["sets"]), vary, int(settings["trials"]), int(p["seed"])
            )
        except (KeyError, TypeError, ValueError, AttributeError, ScenarioError) as e:
            raise ScenarioError(f"{where}: does not hold a sweep plan ({type(e).__name__}: {e})") from None


def _override(key: str, value) -> str:
    return yaml.safe_dump({key: value}, default_flow_style=True, width=10**6).strip()[1:-1]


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
# The sweep


def _check_resume(plan: SweepPlan, out: Path, columns: list[str], resume: bool) -> list[dict]:
    """The records of the earlier runs of this sweep in ``out`` ([] for a new folder); a
    ScenarioError when ``out`` holds a sweep this one cannot continue."""
    results = out / RESULTS
    if not (results.exists() and results.stat().st_size > 0):
        return []
    if not resume:
        raise ScenarioError(
            f"--out: {out} already holds a sweep ({RESULTS}); pass --resume to continue it or choose another folder"
        )
    old = read_settings(out)
    if old.get("plan") != plan.settings():
        raise ScenarioError(
            f"--resume: {out} holds a different sweep (file, scenario, --set, --vary or --seed "
            f"differ: {old.get('plan')})"
        )
    cols, _ = read_rows(results)
    if cols != columns:
        raise ScenarioError(f"--resume: {results} has other columns than this sweep writes")
    return old.get("runs", [])


def _other_code(earlier_runs: list[dict], out: Path) -> list[str]:
    """A warning when the trials on disk were run by other lbdrake code than this run's (its
    source hash, ``versions.source_hash``): resuming mixes rows of both in one results file."""
    now = source_hash()
    # A run that ran no trial (a resume with none left) left no rows; a killed one did.
    ran = [r for r in earlier_runs if r.get("trials_run", 1) > 0]
    others = sorted({r.get("versions", {}).get("lbdrake_source") or "not recorded" for r in ran} - {now})
    if not others:
        return []
    return [
        f"warning: {out} holds trials run by other lbdrake code (source {', '.join(others)}; "
        f"this run's is {now}): the results will mix rows of both. Start in an empty folder to "
        "compare like with like."
    ]


def read_settings(folder: Path) -> dict:
    """The sweep.json of ``folder`` ({} when there is none); a ScenarioError when it is not JSON."""
    path = Path(folder) / SETTINGS
    if not path.exists():
        return {}
    try:
        settings = json.loads(path.read_bytes())
    except ValueError as e:
        raise ScenarioError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(settings, dict):
        raise ScenarioError(f"{path}: not a sweep's settings (a JSON {type(settings).__name__})")
    return settings


def checked_results(folder: Path) -> tuple[list[dict], list[BadRecord], dict]:
    """results.csv's rows that count, in trial order, the lines that do not, and the sweep's
    settings: rows are checked against the plan of sweep.json (without one, for their types
    only). Reads only."""
    folder = Path(folder)
    settings = read_settings(folder)
    plan = SweepPlan.of_settings(settings, str(folder / SETTINGS)) if settings else None
    good, bad = check_rows(folder / RESULTS, plan.header if plan else None, row_types())
    return sorted(good.values(), key=lambda r: int(r["trial"])), bad, settings


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def sweep(
    plan: SweepPlan,
    out: Path,
    workers: int = 2,
    scheduler: str | None = None,
    resume: bool = False,
    progress: bool = True,
    log=print,
    executor=None,
) -> Path:
    """Runs the sweep; returns the results file. Bad input raises ScenarioError before any trial.
    ``executor``: a trials executor (default: Dask, on ``scheduler`` or ``workers`` local processes)."""
    out = Path(out)
    columns = ["trial", "status", "error", "seed", *[f"vary:{k}" for k in plan.vary], *outcome_fields()]
    store = CsvFile(out, columns, row_types(), plan.header)
    check_plan(plan)
    earlier_runs = _check_resume(plan, out, columns, resume)
    for warning in _other_code(earlier_runs, out):
        log(warning)
    trials = [plan.trial(i) for i in range(plan.trials)]
    on_disk, bad = store.check(trials)
    todo = [t for t in trials if t.key not in on_disk]
    rerun = {t.key for t in todo}
    for b in bad:
        log(f"{b}: not counted" + (f"; trial {b.trial} runs again" if b.trial in rerun else ""))
    executor = executor or DaskCluster(scheduler, workers)
    # Connect before touching the folder: an unreachable scheduler leaves nothing behind.
    with executor if todo else contextlib.nullcontext():
        # One record per invocation: a resumed sweep keeps the record of the runs before it.
        this_run = dict(
            workers=workers, scheduler=scheduler, versions=versions(), started=_now(), trials_on_disk=len(on_disk)
        )
        settings = dict(plan=plan.settings(), trials=plan.trials, runs=earlier_runs + [this_run])
        out.mkdir(parents=True, exist_ok=True)
        (out / SETTINGS).write_text(json.dumps(settings, indent=1) + "\n")
        log(f"sweep {plan.file} / {plan.scenario}: {plan.trials} trials, {len(on_disk)} on disk, {len(todo)} to run")
        t0 = time.perf_counter()
        restarts = 0
        if todo:
            bar = _progress_bar(len(todo), progress)
            restarts = run_pending(todo, store, executor, lambda done: bar.update(1))
            bar.close()
    rows = store.finish(trials)
    wall = time.perf_counter() - t0
    this_run.update(finished=_now(), wall_time_s=wall, trials_run=len(todo), worker_restarts=restarts)
    (out / SETTINGS).write_text(json.dumps(settings, indent=1) + "\n")
    errors = sum(r["status"] != "ok" for r in rows)
    log(
        f"{len(todo)} trials in {wall:.1f} s ({len(todo) / max(wall, 1e-9):.2f} trials/s); {errors} recorded with "
        f"an error; results in {store.results}"
    )
    line = restarts_line(restarts)
    if line:
        log(line)
    return store.results


def _progress_bar(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, disable=not enabled, unit="trial", smoothing=0.1)
