"""Seed 003 reproduced in closed loop: tables 2 and 8 and the V2I robustness matrix.

This module holds the trial specs (which scenario, overrides and seed each trial of each table
runs) and the tables in the paper's layout next to its numbers. The trials run on the trial
engine (``lbdrake/evaluation/trials.py``): each builds its own diagram and runs on the EKF and
sensor perception (lidar + stereo on the rover, the pole camera over V2I), and its record goes to
``out/<part>/<key>.json``; ``reproduce`` skips trials already recorded ok (resume) and runs again
the ones recorded with an error.
"""

from __future__ import annotations

import dataclasses as dc
import math
from pathlib import Path

import numpy as np

from lbdrake.evaluation.trials import InProcess, ProcessPool, Trial, run_into_folder
from lbdrake.paths import DIAGRAMS_DIR

BLIND_CORNER = DIAGRAMS_DIR / "blind_corner.yaml"
TABLE8 = DIAGRAMS_DIR / "seed003_table8.yaml"

# Seed 003 table 1: the RC car's global baseline, 2.975 +- 0.681 m/s. Trial speeds are drawn from
# it (seeded), kept within what the hobby car does (table 1's segment speeds).
RC_SPEED_MEAN, RC_SPEED_SD, RC_SPEED_RANGE = 2.975, 0.681, (1.5, 4.5)
# Table 1's ten trial means: the SD above is that of segment speeds within trials, so the trials
# themselves varied much less (2.29-3.05 m/s). ``--rc-speeds table1`` runs trial k at mean k.
TABLE1_TRIAL_MEANS = (3.045, 2.292, 2.978, 2.922, 3.012, 2.988, 2.972, 3.018, 2.961, 2.937)
RC_SPEED_MODELS = ("normal", "table1")
# The fast sensor modes for sweeps: stereo depth from the renderer plus its noise law (the
# full SGBM mode is what tests check it against).
COMMON = ("ego.stereo.mode: fast",)
NEAR_MISS_M = 0.5

# Seed 003 table 2, per condition: (found t, cmd), (in front t, cmd), (reaction t, cmd) or None.
PAPER_TABLE2 = {
    "condition_1": (
        "Robot 1.0 m / RC 4.5 m (both far)",
        "pre-intersection target clearance (high risk)",
        [
            (1.79, 1.284, 2.11, 1.284, (1.79, 0.7746)),
            (2.20, 1.095, 2.62, 1.284, None),
            (1.95, 1.284, 2.27, 1.284, None),
            (2.08, 1.284, 2.50, 1.095, (2.27, 0.5478)),
            (2.20, 1.095, 3.10, 1.095, (2.21, 0.5478)),
            (2.33, 1.200, 3.10, 1.095, None),
            (2.24, 1.200, 2.84, 1.095, (2.52, 0.5477)),
            (1.92, 1.200, 2.56, 1.200, None),
            (2.22, 1.200, 2.79, 1.095, None),
            (2.24, 1.095, 2.88, 1.095, None),
        ],
    ),
    "condition_2": (
        "Robot 1.0 m / RC 3.0 m (RC near corner)",
        "early target intersection clearance",
        [
            (1.98, 1.095, 2.49, 1.095, None),
            (2.05, 1.095, 2.56, 1.095, None),
            (1.76, 1.200, 2.34, 1.200, (2.4, 0.7746)),
            (1.70, 1.200, 2.24, 1.200, (2.59, 0.7746)),
            (1.70, 1.200, 2.31, 1.200, None),
            (2.27, 1.200, 2.82, 1.200, None),
            (1.99, 1.200, 2.69, 1.095, None),
            (1.41, 1.200, 1.95, 1.095, None),
            (1.95, 1.095, 2.59, 1.095, None),
            (1.95, 1.200, 2.49, 1.200, None),
        ],
    ),
    "condition_3": (
        "Robot 0.5 m / RC 4.5 m (robot near corner)",
        "cross-traffic interception collision",
        [
            (2.08, 1.095, 3.65, 1.095, None),
            (2.02, 1.095, 3.49, 0.949, None),
            (1.85, 1.095, 3.58, 0.776, None),
            (2.01, 1.095, 3.58, 0.949, None),
            (1.60, 0.949, 3.07, 1.095, None),
            (1.88, 0.949, 3.16, 0.949, None),
            (1.96, 0.949, 3.08, 1.095, None),
            (1.79, 0.949, 2.98, 0.949, None),
            (0.93, 1.225, 2.05, 0.949, None),
            (1.85, 1.225, 2.81, 1.095, None),
        ],
    ),
}

# Seed 003 table 8: case -> (scenario, distance from object m, response s, braking m, speed m/s).
PAPER_TABLE8 = {
    1: ("Static object (front)", 1.3, 0.3, 1.0, 2.0),
    2: ("Static object (side)", 1.1, 0.4, 0.9, 2.5),
    3: ("Slowly moving object", 1.5, 0.25, 1.2, 2.3),
    4: ("Slowly moving object", 1.0, 0.5, 0.8, 2.0),
    5: ("Static object, low light", 1.7, 0.35, 1.3, 2.1),
    6: ("Slowly moving object", 1.4, 0.2, 1.1, 2.2),
    7: ("Slowly moving object", 1.2, 0.45, 0.95, 2.3),
    8: ("Fast moving object", 1.0, 0.3, 0.9, 2.1),
    9: ("Static object, wet floor (mu 0.5)", 1.4, 0.4, 1.0, 2.2),
    10: ("Slowly moving object", 1.3, 0.3, 1.1, 2.3),
}
TABLE8_SCENARIOS = {
    1: "case_1_static_front",
    2: "case_2_static_side",
    3: "case_3_slow_crossing",
    4: "case_4_slow_crossing",
    5: "case_5_static_low_light",
    6: "case_6_slow_crossing",
    7: "case_7_slow_crossing",
    8: "case_8_fast_crossing",
    9: "case_9_wet_static_front",
    10: "case_10_slow_crossing",
}

MATRIX_LATENCIES_S = (0.0, 0.1, 0.3, 0.5)
MATRIX_LOSSES = (0.0, 0.1, 0.3, 0.5)
PARTS = ("table2", "table8", "matrix")


@dc.dataclass(frozen=True)
class TrialSpec:
    key: str  # unique; the result file's name
    part: str  # table2 | table8 | matrix
    file: str
    scenario: str
    overrides: tuple[str, ...]
    meta: dict

    def trial(self) -> Trial:
        """The trial as the engine runs it: stored as ``<part>/<key>.json``, its record led by
        the spec's own fields; the matrix's trials also record whether stopping was feasible."""
        header = dict(
            key=self.key,
            part=self.part,
            file=Path(self.file).name,
            scenario=self.scenario,
            overrides=list(self.overrides),
            **self.meta,
        )
        return Trial(
            f"{self.part}/{self.key}",
            self.file,
            self.scenario,
            self.overrides,
            header,
            stopping_feasible if self.part == "matrix" else None,
        )


def rc_speeds(n: int, seed: int) -> list[float]:
    rng = np.random.default_rng(seed)
    return [float(np.clip(v, *RC_SPEED_RANGE)) for v in rng.normal(RC_SPEED_MEAN, RC_SPEED_SD, n)]


def table2_specs(trials: int, rc_speed_model: str = "normal") -> list[TrialSpec]:
    specs = []
    for c, condition in enumerate(PAPER_TABLE2):
        if rc_speed_model == "table1":
            speeds = [TABLE1_TRIAL_MEANS[k % len(TABLE1_TRIAL_MEANS)] for k in range(trials)]
            tag = "_t1"
        else:
            speeds = rc_speeds(trials, seed=2000 + c)
            tag = ""
        for policy in ("onboard", "connected"):
            for k, v in enumerate(speeds):
                seed = 2000 + 100 * c + k
                specs.append(
                    TrialSpec(
                        f"{condition}_{policy}{tag}_{k + 1:02d}",
                        "table2",
                        str(BLIND_CORNER),
                        condition,
                        COMMON
                        + (
                            f"policy: {policy}",
                            f"seed: {seed}",
                            f"agents[0].speed_mps: {v:.4f}",
                            "simulation: {duration_s: 8.0, end_when_junction_cleared: true}",
                        ),
                        dict(
                            condition=condition,
                            policy=policy,
                            trial=k + 1,
                            rc_speed_mps=v,
                            seed=seed,
                            rc_speed_model=rc_speed_model,
                        ),
                    )
                )
    return specs


def table8_specs(trials: int) -> list[TrialSpec]:
    specs = []
    for case, scenario in TABLE8_SCENARIOS.items():
        rng = np.random.default_rng(8000 + case)
        for k in range(trials):
            seed = 8000 + 100 * case + k
            # Repeats differ in sensor noise and in where the rover starts (a few cm), as real
            # repeats do; the scan phase and camera frames then fall differently.
            start = -3.0 + float(rng.uniform(-0.1, 0.1))
            specs.append(
                TrialSpec(
                    f"case_{case:02d}_{k + 1:02d}",
                    "table8",
                    str(TABLE8),
                    scenario,
                    COMMON + (f"seed: {seed}", f"ego.start_s_m: {start:.4f}"),
                    dict(case=case, trial=k + 1, seed=seed, start_s_m=start),
                )
            )
    return specs


def matrix_specs(trials: int) -> list[TrialSpec]:
    """Condition 3 (the collision case): onboard policies once per trial, connected policies per
    latency x loss cell; trial k uses the same RC speed and seed in every cell."""
    specs = []
    speeds = rc_speeds(trials, seed=9000)
    # Until the rover is through the junction (or 10 s: onboard_cautious may never be).
    long_run = "simulation: {duration_s: 10.0, end_when_junction_cleared: true}"
    for k, v in enumerate(speeds):
        seed = 9000 + k
        base = COMMON + (f"seed: {seed}", f"agents[0].speed_mps: {v:.4f}", long_run)
        for policy in ("onboard", "onboard_cautious"):
            specs.append(
                TrialSpec(
                    f"{policy}_{k + 1:02d}",
                    "matrix",
                    str(BLIND_CORNER),
                    "condition_3",
                    base + (f"policy: {policy}",),
                    dict(policy=policy, trial=k + 1, rc_speed_mps=v, seed=seed, latency_s=None, loss=None),
                )
            )
        for policy in ("connected", "connected_cautious"):
            for lat in MATRIX_LATENCIES_S:
                for loss in MATRIX_LOSSES:
                    specs.append(
                        TrialSpec(
                            f"{policy}_lat{int(lat * 1000):03d}_loss{int(loss * 100):02d}_{k + 1:02d}",
                            "matrix",
                            str(BLIND_CORNER),
                            "condition_3",
                            base + (f"policy: {policy}", f"v2i.latency_s: {lat}", f"v2i.loss: {loss}"),
                            dict(policy=policy, trial=k + 1, rc_speed_mps=v, seed=seed, latency_s=lat, loss=loss),
                        )
                    )
    return specs


def all_specs(parts, table_trials: int, matrix_trials: int, rc_speed_models=("normal",)) -> list[TrialSpec]:
    out = []
    if "table2" in parts:
        for model in rc_speed_models:
            out += table2_specs(table_trials, model)
    if "table8" in parts:
        out += table8_specs(table_trials)
    if "matrix" in parts:
        out += matrix_specs(matrix_trials)
    return out


# ---------------------------------------------------------------------------------------------
# The matrix's extra measure


def stopping_feasible(result) -> dict:
    """Could the rover have stopped before the RC car's path from its state when the first pole
    camera observation could reach it (first track + the link's latency)? Ground truth."""
    from lbdrake.vehicle.vehicle_forces import stopping_distance

    built, o = result.built, result.outcome
    s = built.scenario
    if o.pole_camera_found_s is None:
        return dict(feasible=False, feasible_reason="the pole camera never tracked the RC car")
    t_avail = o.pole_camera_found_s + s.v2i.latency_s
    t, x = result.series["ego_state"]
    k = min(int(np.searchsorted(t, t_avail)), len(t) - 1)
    v = float(math.hypot(x[3, k], x[4, k]))
    agent = built.agents[0]
    crossing = built.ego.path.crossing(agent.path)
    if crossing is None:
        return dict(feasible=False, feasible_reason="the RC car's path never crosses the rover's")
    s_conflict = crossing[0]
    s_front = built.ego.path.project((x[0, k], x[1, k]))[0] + built.ego.half_length
    room = s_conflict - max(agent.half_length, agent.half_width) - s_front
    need = stopping_distance(v, s.ego.dynamics, s.friction_mu)
    return dict(
        feasible=bool(need <= room),
        room_at_first_observation_m=float(room),
        stopping_need_m=float(need),
        observation_available_s=float(t_avail),
    )


def run_specs(specs: list[TrialSpec], out: Path, jobs: int = 1, progress=print, executor=None) -> list[dict]:
    """Runs the trials not yet on disk (``out/<part>/<key>.json``) and returns every record.
    A trial recorded with an error is run again; finished ones are never repeated. ``executor``:
    a trials executor (default: here for one job, else a local process pool of ``jobs``)."""
    executor = executor or (InProcess() if jobs <= 1 else ProcessPool(jobs))
    return run_into_folder(
        [s.trial() for s in specs],
        out,
        executor,
        progress,
        lambda done: f"{done.trial.header['key']}: {done.record.get('error') or _short(done.record)}",
    )


def _short(rec: dict) -> str:
    return f"{outcome_label(rec)}, min gap {_f(rec.get('min_gap_m'))} m, {rec.get('wall_time_s', 0):.0f} s wall"


# ---------------------------------------------------------------------------------------------
# Tables


def _f(v, fmt="{:.2f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)


def outcome_label(rec: dict) -> str:
    if rec.get("status") != "ok":
        return "error"
    if rec["collision"]:
        return f"collision {rec['collision_speed_mps']:.1f} m/s"
    gap = rec.get("min_gap_m")
    if gap is not None and gap < NEAR_MISS_M:
        return "near miss"
    if rec.get("stopped") and rec.get("brake_cause") == rec.get("threat"):
        return "stopped for RC car"
    return "passed"


def _mean_sd(values) -> str:
    v = [x for x in values if x is not None]
    if not v:
        return "-"
    return f"{np.mean(v):.2f} ± {np.std(v):.2f}" if len(v) > 1 else f"{v[0]:.2f}"


def format_table2(records: list[dict], rc_speed_model: str = "normal") -> str:
    speeds = (
        f"drawn from N({RC_SPEED_MEAN}, {RC_SPEED_SD}) m/s (seeded)"
        if rc_speed_model == "normal"
        else "trial k at table 1's trial-k mean speed"
    )
    lines = [
        f"Seed 003 table 2 — blind-corner baseline, rover 1.2 m/s, RC car speed {speeds}; times from "
        "the start of the run.",
        "Ours: 'found' = first report of the RC car by the rover's own sensors (lidar + stereo); "
        "'front' = RC car on the rover's path ahead of it (truth);",
        "'reaction' = first slow-down or brake for the RC car; speeds are the rover's (paper: its "
        "speed command). Paper columns: found t/cmd, front t/cmd, reaction t/cmd.",
        "",
    ]
    by = {}
    for r in records:
        if r.get("part") == "table2" and r.get("rc_speed_model", "normal") == rc_speed_model:
            by.setdefault((r["condition"], r["policy"]), []).append(r)
    head = (
        f"{'trial':>5} {'RC m/s':>6} | {'ours: outcome':<22} {'min gap':>7} {'found':>11} {'front':>11} "
        f"{'reaction':>11} | {'paper: found':>12} {'front':>11} {'reaction':>11}"
    )
    for condition, (setup, paper_outcome, paper_rows) in PAPER_TABLE2.items():
        for policy in ("onboard", "connected"):
            rows = sorted(by.get((condition, policy), []), key=lambda r: r["trial"])
            if not rows:
                continue
            lines.append(
                f"{condition}: {setup} — policy {policy}"
                + (
                    f" (paper: {paper_outcome})"
                    if policy == "onboard"
                    else " (paper, connected framework: stopped in every case)"
                )
            )
            lines.append(head)
            lines.append("-" * len(head))
            for r in rows:
                ok = r.get("status") == "ok"
                found = f"{_f(r.get('onboard_found_s'))}/{_f(r.get('ego_speed_at_found_mps'))}" if ok else "-"
                front = f"{_f(r.get('in_front_s'))}/{_f(r.get('ego_speed_at_in_front_mps'))}" if ok else "-"
                t_react = r.get("slow_onset_s") if r.get("slow_onset_s") is not None else r.get("brake_onset_s")
                react = (
                    f"{_f(t_react)}/{_f(r.get('ego_speed_at_reaction_mps'))}"
                    if ok and r.get("ego_speed_at_reaction_mps") is not None
                    else "-"
                )
                p = paper_rows[r["trial"] - 1] if policy == "onboard" and r["trial"] <= len(paper_rows) else None
                paper = (
                    (
                        f"{p[0]:.2f}/{p[1]:.3f} {p[2]:>5.2f}/{p[3]:.3f} "
                        f"{(f'{p[4][0]:.2f}/{p[4][1]:.3f}' if p[4] else '-'):>11}"
                    )
                    if p
                    else ""
                )
                lines.append(
                    f"{r['trial']:>5} {r['rc_speed_mps']:>6.2f} | {outcome_label(r):<22} "
                    f"{_f(r.get('min_gap_m')):>7} {found:>11} {front:>11} {react:>11} | {paper:>37}"
                )
            lines.append("  " + _summary(rows) + "\n")
    lines.append(
        "Paper: conditions 1-2 pass-by without collision at near-zero margin (6 of 20 slowed, none "
        "stopped for the RC car); condition 3 collided 10/10; with the connected framework every "
        "case stopped (table 8)."
    )
    return "\n".join(lines)


def _summary(rows: list[dict]) -> str:
    ok = [r for r in rows if r.get("status") == "ok"]
    n = len(rows)
    coll = sum(r["collision"] for r in ok)
    near = sum(outcome_label(r) == "near miss" for r in ok)
    stop = sum(bool(r.get("stopped")) and r.get("brake_cause") == r.get("threat") and not r["collision"] for r in ok)
    found = sum(r.get("onboard_found_s") is not None for r in ok)
    err = n - len(ok)
    return (
        f"ours: {coll}/{n} collisions, {near}/{n} near misses (< {NEAR_MISS_M} m), {stop}/{n} stopped for "
        f"the RC car, RC car found by onboard sensors in {found}/{n}" + (f", {err} errors" if err else "")
    )


def format_table8(records: list[dict]) -> str:
    by = {}
    for r in records:
        if r.get("part") == "table8":
            by.setdefault(r["case"], []).append(r)
    head = (
        f"{'case':>4} {'scenario':<34} {'speed':>5} | {'distance m':>11} {'response s':>12} {'braking m':>11} "
        f"{'stopped':>8} | {'paper: dist':>11} {'resp':>5} {'brake':>5} {'speed':>5}"
    )
    lines = [
        "Seed 003 table 8 — connected system braking tests (mean ± SD over the trials; policy connected,",
        "EKF + sensor perception). distance = true gap to the object when braking began; response = from the",
        "first report of a moving object (any sensor) to the first reaction, or for an object at rest from",
        "when braking became necessary (true gap <= the controller's stopping need) to the brake command;",
        "braking = distance driven from the brake command to standstill. Case geometry is ours (see",
        "diagrams/seed003_table8.yaml).",
        "",
        head,
        "-" * len(head),
    ]
    for case, (name, p_dist, p_resp, p_brake, p_speed) in PAPER_TABLE8.items():
        rows = by.get(case, [])
        if not rows:
            continue
        kinds = [table8_status(r) for r in rows]
        stopped = [r for r, k in zip(rows, kinds) if k == "S"]
        reacted = [r for r, k in zip(rows, kinds) if k in "SY"]
        status = " ".join(f"{kinds.count(k)}{k}" for k in "SYFCE" if kinds.count(k))
        cruise = _cruise_of(case)
        lines.append(
            f"{case:>4} {name:<34} {cruise:>5.1f} | {_mean_sd(r.get('gap_at_brake_m') for r in stopped):>11} "
            f"{_mean_sd(r.get('response_time_s') for r in reacted):>12} "
            f"{_mean_sd(r.get('braking_distance_m') for r in stopped):>11} {status:>8} | "
            f"{p_dist:>11.1f} {p_resp:>5.2f} {p_brake:>5.2f} {p_speed:>5.1f}"
        )
    lines.append(
        "Status: S stopped for the object, Y yielded (slowed and let it pass, no collision), F stopped for "
        "something else first (a false stop), C collision, E error. Distance and braking over S trials."
    )
    lines.append("Paper: all stopped successfully, response 0.2-0.45 s, braking 0.8-1.3 m.")
    return "\n".join(lines)


def table8_status(r: dict) -> str:
    if r.get("status") != "ok":
        return "E"
    if r["collision"]:
        return "C"
    if r.get("brake_cause") == r.get("threat") and r.get("stopped"):
        return "S"
    if r.get("brake_onset_s") is not None and (
        r.get("slow_onset_s") is None or r["brake_onset_s"] <= r["slow_onset_s"]
    ):
        return "F"  # braked for something else before reacting to the object
    return "Y"


def _cruise_of(case: int) -> float:
    import yaml

    data = yaml.safe_load(TABLE8.read_text())
    return float(data[TABLE8_SCENARIOS[case]]["ego"]["cruise_speed_mps"])


def format_matrix(records: list[dict]) -> str:
    rows = [r for r in records if r.get("part") == "matrix"]
    if not rows:
        return ""
    lines = [
        "Robustness matrix — condition 3 (robot 0.5 m / RC car 4.5 m from the corner), RC speed drawn per trial,",
        "rover 1.2 m/s. Cell: collisions / trials, [collisions where stopping was feasible at the first",
        "observation + latency], mean time to clear the junction (s; '-' = not cleared in 10 s, '*' = some not).",
        "",
    ]
    for policy in ("onboard", "onboard_cautious"):
        rs = [r for r in rows if r["policy"] == policy]
        if rs:
            lines.append(f"{policy:<19} (no link): {_cell(rs)}")
    lines.append("")
    for policy in ("connected", "connected_cautious"):
        rs = [r for r in rows if r["policy"] == policy]
        if not rs:
            continue
        head = f"{policy:<19} " + " ".join(f"{'loss ' + str(int(loss * 100)) + ' %':>20}" for loss in MATRIX_LOSSES)
        lines += [head, "-" * len(head)]
        for lat in MATRIX_LATENCIES_S:
            cells = [_cell([r for r in rs if r["latency_s"] == lat and r["loss"] == loss]) for loss in MATRIX_LOSSES]
            lines.append(f"{'latency ' + str(int(lat * 1000)) + ' ms':<19} " + " ".join(f"{c:>20}" for c in cells))
        lines.append("")
    cc = [r for r in rows if r["policy"] == "connected_cautious" and r.get("status") == "ok"]
    bad = [r for r in cc if r["collision"] and r.get("feasible")]
    lines.append(
        f"connected_cautious: {len(bad)} collisions in {sum(bool(r.get('feasible')) for r in cc)} trials "
        f"where stopping was feasible at first observation ({sum(r['collision'] for r in cc)} collisions "
        f"in {len(cc)} trials overall)."
    )
    return "\n".join(lines)


def _cell(rs: list[dict]) -> str:
    if not rs:
        return "-"
    ok = [r for r in rs if r.get("status") == "ok"]
    coll = sum(r["collision"] for r in ok)
    feas_coll = sum(r["collision"] and bool(r.get("feasible")) for r in ok)
    clear = [r["junction_clear_s"] for r in ok if r.get("junction_clear_s") is not None]
    t = f"{np.mean(clear):.2f}" if clear and len(clear) == len(ok) else (f"{np.mean(clear):.2f}*" if clear else "-")
    err = len(rs) - len(ok)
    feas = f"[{feas_coll}]" if any("feasible" in r for r in ok) else ""
    return f"{coll}/{len(rs)}{feas} {t}" + (f" E{err}" if err else "")


def reproduce(
    out: Path,
    parts=PARTS,
    table_trials: int = 10,
    matrix_trials: int = 3,
    jobs: int = 1,
    progress=print,
    rc_speed_models=RC_SPEED_MODELS,
    executor=None,
) -> str:
    """Runs (or resumes) the parts' trials into ``out`` and returns the report, also written to
    ``out/report.txt``."""
    specs = all_specs(parts, table_trials, matrix_trials, rc_speed_models)
    records = run_specs(specs, out, jobs=jobs, progress=progress, executor=executor)
    out.mkdir(parents=True, exist_ok=True)
    text = []
    if "table2" in parts:
        text += [format_table2(records, m) for m in rc_speed_models]
    if "table8" in parts:
        text.append(format_table8(records))
    if "matrix" in parts:
        text.append(format_matrix(records))
    report = "\n\n".join(t for t in text if t)
    errors = [r for r in records if r.get("status") != "ok"]
    if errors:
        report += f"\n\n{len(errors)} trials raised; their errors are in their files under {out}:\n" + "\n".join(
            f"  {r['key']}: {r.get('error')}" for r in errors[:10]
        )
    (out / "report.txt").write_text(report + "\n")
    return report
