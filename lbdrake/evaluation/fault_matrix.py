"""The fault matrix: every single fault of the fault timeline (lbdrake/faults/timeline.py) at
three start times x the four policies on seed 003's condition 3 (sensor stack, EKF), and the
localization faults on one car-park drive -- each run checked against what physics allows once
the fault began.

Start times, on condition 3 (the pole camera has the RC car in view from t = 0, so nothing can
start before the first observation itself): ``before`` -- the fault from t = 0, before the first
observation reaches the rover; ``at`` -- from the moment the first observation could reach the
controller (the connected stack's pipeline latency, lbdrake/analysis/feasibility.py); ``after``
-- AFTER_S later, when the rover has had the agent for that long. Every fault lasts LENGTH_S
(the whole encounter). Faults on a producer a policy does not have (the link and the pole camera
for the onboard policies) are not run.

Physics per run (``expect_under_fault``): the feasibility analysis with the faulted channel's
data withheld in the window (a stereo blackout or freeze: the stereo camera's; a lidar one: the
lidar's and the stereo camera's, whose points reach the detector with the scans; a pole-camera
fault or a link outage or freeze: the pole camera's), so "avoidable" means some remaining
channel still shows the agent in time to stop short, clear or let it pass. For the cautious
``connected_cautious`` -- which promises to treat missing V2I data as a hidden agent -- it is also
avoidable when the rover could still stop short had it braked fully one message period after
the fault began (the earliest a missing message can be noticed). Faults of localization (IMU,
GNSS, scan matcher) withhold no perception channel.

The car-park drive (diagrams/parking_garage.yaml ``garage_drive``, shortened) has no agent: its
runs say whether the rover stays off the walls and how far the EKF drifts while the fault lasts
(``drift_mps``: the growth of the horizontal error over the window, per second of it -- the
INS-only drift of a lidar or scan-matcher blackout).
"""

from __future__ import annotations

import dataclasses as dc
import functools
from pathlib import Path

import numpy as np

from lbdrake.paths import DIAGRAMS_DIR

BLIND_CORNER, CONDITION = "blind_corner.yaml", "condition_3"
GARAGE, GARAGE_DRIVE = "parking_garage.yaml", "garage_drive"
POLICIES = ("onboard", "onboard_cautious", "connected", "connected_cautious")
LENGTH_S = 2.0
AFTER_S = 0.5
# The garage drive: cut to 40 s (the rover is deep in the car park's GNSS outage from ~11 s).
GARAGE_DURATION_S = 40.0
GARAGE_STARTS_S = (15.0, 25.0, 35.0)
# And one long lidar blackout, for the INS-only drift per second of blackout.
GARAGE_LONG_BLACKOUT = (20.0, 10.0)  # start, length (s)
# A consumer MEMS IMU after a shock (lbdrake/faults/timeline.py's bounds are 20x this).
BIAS_STEP = [0.5, 0.0, 0.0, 0.0, 0.0, 0.05]


@dc.dataclass(frozen=True)
class MatrixFault:
    label: str
    target: str
    kind: str
    extra: tuple = ()  # (("bias", [...]),) and the like

    def yaml(self, start_s: float, length_s: float) -> str:
        fields = dict(target=self.target, kind=self.kind, start_s=round(start_s, 3), end_s=round(start_s + length_s, 3))
        fields.update(dict(self.extra))
        body = ", ".join(f"{k}: {v}" for k, v in fields.items())
        return f"faults: [{{{body}}}]"


BLIND_CORNER_FAULTS = (
    MatrixFault("lidar blackout", "lidar", "blackout"),
    MatrixFault("lidar freeze", "lidar", "freeze"),
    MatrixFault("stereo blackout", "stereo", "blackout"),
    MatrixFault("stereo freeze", "stereo", "freeze"),
    MatrixFault("pole camera blackout", "pole_camera", "blackout"),
    MatrixFault("V2I outage", "v2i", "outage"),
    MatrixFault("V2I freeze", "v2i", "freeze"),
    MatrixFault("IMU bias step", "imu", "bias_step", (("bias", BIAS_STEP),)),
    MatrixFault("IMU blackout", "imu", "blackout"),
    MatrixFault("scan matcher blackout", "scan_matcher", "blackout"),
)
GARAGE_FAULTS = (
    MatrixFault("lidar blackout", "lidar", "blackout"),
    MatrixFault("scan matcher blackout", "scan_matcher", "blackout"),
    MatrixFault("IMU bias step", "imu", "bias_step", (("bias", BIAS_STEP),)),
    MatrixFault("IMU blackout", "imu", "blackout"),
    MatrixFault("GNSS blackout", "gnss", "blackout"),
)
CONNECTED_ONLY = ("pole_camera", "v2i")
# Which perception channels (feasibility.py's names) a fault's target withholds: the stereo
# points reach the detector with the lidar's scans (lidar_stereo_fusion.py), so a silent lidar
# silences both.
WITHHELD_CHANNELS = {
    "lidar": ("lidar", "stereo"),
    "stereo": ("stereo",),
    "pole_camera": ("pole_camera",),
    "v2i": ("pole_camera",),
}


@functools.cache
def start_times(file: Path | None = None) -> dict[str, float]:
    """``before``, ``at`` and ``after`` on condition 3, from the connected stack's physics
    (computed once per file and process; do not change the returned dict)."""
    from lbdrake.analysis.feasibility import expect_case
    from lbdrake.scenario import load_scenario

    s = load_scenario(file or DIAGRAMS_DIR / BLIND_CORNER, CONDITION, ["policy: connected"])
    known = min(c.known_s for e in expect_case(s).agents for c in e.channels)
    return {"before": 0.0, "at": round(known, 3), "after": round(known + AFTER_S, 3)}


def matrix_measure(result) -> dict:
    """A run's extra record fields: the growth of the EKF's horizontal error over the fault
    window, per second of it."""
    from lbdrake.estimation.accuracy import errors

    if "ekf_pose" not in result.series or not result.built.scenario.faults:
        return {}
    f = result.built.scenario.faults[0]
    t, _, _, e = errors(result.series)
    horizontal = np.hypot(e[:, 0], e[:, 1])
    a, b = f.start_s, min(f.end_s, float(t[-1]))
    if b <= a:
        return {}
    ia, ib = int(np.searchsorted(t, a)), min(int(np.searchsorted(t, b)), len(t) - 1)
    after = horizontal[ib : min(len(t), ib + int(round(2.0 / max(t[1] - t[0], 1e-9))))]
    return dict(
        error_at_start_m=float(horizontal[ia]),
        error_at_end_m=float(horizontal[ib]),
        error_peak_2s_after_m=float(after.max()) if len(after) else None,
        drift_mps=float((horizontal[ib] - horizontal[ia]) / (b - a)),
    )


def matrix_trials(file_dir: Path | None = None) -> list:
    from lbdrake.evaluation.trials import Trial

    d = Path(file_dir or DIAGRAMS_DIR)
    starts = start_times(d / BLIND_CORNER)
    # A run ends once the rover is through the junction (what follows is the drive to the far wall).
    through = "simulation.end_when_junction_cleared: true"
    out = []
    for policy in POLICIES:
        out.append(
            Trial(
                key=f"blind_corner/{policy}/no_fault",
                file=str(d / BLIND_CORNER),
                scenario=CONDITION,
                overrides=(f"policy: {policy}", through),
                header=dict(site="blind_corner", policy=policy, fault="no fault", start="-"),
                measure=matrix_measure,
            )
        )
        for fault in BLIND_CORNER_FAULTS:
            if fault.target in CONNECTED_ONLY and not policy.startswith("connected"):
                continue
            for when, t0 in starts.items():
                out.append(
                    Trial(
                        key=f"blind_corner/{policy}/{fault.target}_{fault.kind}_{when}",
                        file=str(d / BLIND_CORNER),
                        scenario=CONDITION,
                        overrides=(f"policy: {policy}", through, fault.yaml(t0, LENGTH_S)),
                        header=dict(site="blind_corner", policy=policy, fault=fault.label, start=when, start_s=t0),
                        measure=matrix_measure,
                    )
                )
    garage = (f"simulation.duration_s: {GARAGE_DURATION_S}",)
    out.append(
        Trial(
            key="garage/no_fault",
            file=str(d / GARAGE),
            scenario=GARAGE_DRIVE,
            overrides=garage,
            header=dict(site="garage", policy="onboard", fault="no fault", start="-"),
            measure=matrix_measure,
        )
    )
    for fault in GARAGE_FAULTS:
        starts_g = GARAGE_STARTS_S if fault.target == "lidar" else (GARAGE_STARTS_S[1],)
        if fault.target == "gnss":
            starts_g = (2.0,)  # outside, where GNSS works
        for t0 in starts_g:
            out.append(
                Trial(
                    key=f"garage/{fault.target}_{fault.kind}_{t0:g}s",
                    file=str(d / GARAGE),
                    scenario=GARAGE_DRIVE,
                    overrides=(*garage, fault.yaml(t0, LENGTH_S)),
                    header=dict(site="garage", policy="onboard", fault=fault.label, start=f"{t0:g} s", start_s=t0),
                    measure=matrix_measure,
                )
            )
    t0, length = GARAGE_LONG_BLACKOUT
    for grade in (None, "consumer"):  # the drive's tactical IMU, and a consumer MEMS one
        imu = () if grade is None else (f"ego.imu.grade: {grade}",)
        out.append(
            Trial(
                key=f"garage/lidar_blackout_{t0:g}s_for_{length:g}s" + (f"_{grade}_imu" if grade else ""),
                file=str(d / GARAGE),
                scenario=GARAGE_DRIVE,
                overrides=(*garage, *imu, GARAGE_FAULTS[0].yaml(t0, length)),
                header=dict(
                    site="garage",
                    policy="onboard",
                    fault=f"lidar blackout {length:g} s" + (f", {grade} IMU" if grade else ""),
                    start=f"{t0:g} s",
                    start_s=t0,
                ),
                measure=matrix_measure,
            )
        )
    return out


# ---------------------------------------------------------------------------------------------
# Physics under a fault


@dc.dataclass(frozen=True)
class FaultExpectation:
    avoidable: bool
    why: str


def expect_under_fault(file: str, scenario: str, overrides) -> FaultExpectation | None:
    """What physics allows once the trial's fault began (None: no agent, nothing to expect)."""
    from lbdrake.analysis.feasibility import case_of, expect
    from lbdrake.scenario import load_scenario

    s = load_scenario(file, scenario, list(overrides))
    if not s.agents:
        return None
    case = case_of(s)
    fault = s.faults[0] if s.faults else None
    channels = WITHHELD_CHANNELS.get(fault.target, ()) if fault is not None else ()
    if channels:
        case = dc.replace(case, outages={c: ((fault.start_s, fault.end_s),) for c in channels})
    e = expect(case)
    if e.avoidable:
        return FaultExpectation(True, e.summary)
    if s.policy == "connected_cautious" and "pole_camera" in channels:
        notice = fault.start_s + 1.0 / s.v2i.rate_hz
        need = case.stopping_distance_m + case.stop_margin_m
        room = min(a.conflict.zone_near_x_m for a in e.agents) - float(case.rover.front_x(notice))
        if room >= need:
            return FaultExpectation(True, f"stop at the fault ({room:.2f}>={need:.2f} m)")
    return FaultExpectation(False, e.summary)


# ---------------------------------------------------------------------------------------------
# Running and the table


def run_matrix(out, jobs: int = 2, progress=print) -> tuple[list, list[dict]]:
    from lbdrake.evaluation.trials import InProcess, ProcessPool, run_into_folder

    trials = matrix_trials()
    executor = InProcess() if jobs <= 1 else ProcessPool(jobs)
    # connected_cautious first: its rows carry the matrix's goal.
    order = sorted(trials, key=lambda t: t.header["policy"] != "connected_cautious")
    records = run_into_folder(
        order, Path(out), executor, progress, lambda done: f"{done.trial.key}: {_verdict(done.record)}"
    )
    by_key = {t.key: r for t, r in zip(order, records)}
    return trials, [by_key[t.key] for t in trials]


def _verdict(rec: dict) -> str:
    if rec.get("status") != "ok":
        return f"error ({rec.get('error')})"
    if rec["collision"]:
        return f"COLLISION with {rec['collision_with']}"
    if rec.get("junction_clear_s") is not None:
        return f"cleared at {rec['junction_clear_s']:.2f} s"
    return f"held ({rec.get('end_reason')})"


def _detection(rec: dict) -> str:
    faults = rec.get("faults") or []
    if not faults:
        return "-"
    f = faults[0]
    if f.get("detected_s") is None:
        return "not detected"
    how = (f.get("detection") or "").split(":")[0]
    reacted = f.get("reacted_s")
    return f"{f['detected_s']:.2f} s ({how})" + ("" if reacted is None else f", reacted {reacted:.2f} s")


def _summary(trials, by, cells) -> list[str]:
    """Per fault (rows) and policy (columns): collisions / runs, with how many physics allowed
    avoiding ("3/3 (0 av.)": three collisions, none avoidable), and how the fault was detected."""
    faults = list(dict.fromkeys(t.header["fault"] for t in trials if t.header["site"] == "blind_corner"))
    head = f"{'fault (x before, at, after)':<28}" + "".join(f" {p:>20}" for p in POLICIES) + "  detected by"
    out = ["Collisions / runs (how many of them avoidable by physics once the fault began):", "", head, "-" * len(head)]
    for fault in faults:
        row = f"{fault:<28}"
        how = []
        for p in POLICIES:
            c = cells.get((fault, p))
            if not c:
                row += f" {'n/a':>20}"
                continue
            hits = sum(h for h, _, _ in c)
            avoid = sum(h and a for h, a, _ in c)
            row += f" {f'{hits}/{len(c)} ({avoid} av.)':>20}"
            for _, _, rec in c:
                f = (rec.get("faults") or [None])[0]
                if f and f.get("detected_s") is not None:
                    name = (f.get("detection") or "").split(":")[0].split(" (")[0]
                    name = "its stamps stand still (logs)" if "stopped advancing" in name else name
                    if name not in how:
                        how.append(name)
        out.append(row + "  " + (" / ".join(how) or "-"))
    return out


def format_matrix(trials: list, records: list[dict]) -> tuple[str, dict]:
    """The blind-corner table (collisions, physics, detection) and the garage table (drift)."""
    by = {t.key: r for t, r in zip(trials, records)}
    lines, totals, cells = _blind_corner_table(trials, by)
    lines = _summary(trials, by, cells) + [""] + lines + _garage_table(trials, by)
    return "\n".join(lines), totals


def _blind_corner_table(trials: list, by: dict) -> tuple[list[str], dict, dict]:
    """The blind-corner table's lines (collisions, physics, detection), the totals, the cells."""
    head = (
        f"{'fault':<22} {'start':<6} {'policy':<18} {'physics (once the fault began)':<34} | {'outcome':<26} | detected"
    )
    lines = [
        "Condition 3 (sensor stack, EKF), each fault for "
        f"{LENGTH_S:g} s from: " + ", ".join(f"{k} {v:.3f} s" for k, v in start_times().items()),
        "",
        head,
        "-" * len(head),
    ]
    totals = dict(runs=0, collisions=0, avoidable_collisions=0, cautious_avoidable_collisions=0, errors=0)
    cells = {}
    for t in trials:
        if t.header["site"] != "blind_corner" or t.key not in by:
            continue
        rec = by[t.key]
        exp = expect_under_fault(t.file, t.scenario, t.overrides)
        totals["runs"] += 1
        totals["errors"] += rec.get("status") != "ok"
        hit = rec.get("status") == "ok" and rec["collision"]
        totals["collisions"] += hit
        avoidable = exp is not None and exp.avoidable
        totals["avoidable_collisions"] += hit and avoidable
        totals["cautious_avoidable_collisions"] += hit and avoidable and t.header["policy"] == "connected_cautious"
        phys = (
            "-"
            if exp is None
            else (exp.why if exp.avoidable or exp.why.startswith("unavoidable") else "unavoidable: " + exp.why)
        )
        flag = "  <- avoidable collision" if hit and avoidable else ""
        cells.setdefault((t.header["fault"], t.header["policy"]), []).append((hit, avoidable, rec))
        lines.append(
            f"{t.header['fault']:<22} {t.header['start']:<6} {t.header['policy']:<18} {phys:<34.34} | "
            f"{_verdict(rec):<26.26} | {_detection(rec)}{flag}"
        )
    lines += [
        "",
        f"{totals['runs']} runs: {totals['collisions']} collisions, {totals['avoidable_collisions']} of them "
        f"avoidable by physics once the fault began ({totals['cautious_avoidable_collisions']} for "
        f"connected_cautious); {totals['errors']} errors.",
        "",
    ]
    return lines, totals, cells


def _garage_table(trials: list, by: dict) -> list[str]:
    """The garage table's lines: the EKF's error at each fault's start and end, the INS drift."""
    ghead = (
        f"{'fault':<33} {'start':<6} | {'outcome':<26} | {'err start':>9} {'err end':>8} {'drift m/s':>9} | detected"
    )
    lines = [
        f"Car-park drive (garage_drive, {GARAGE_DURATION_S:g} s, EKF), each fault for {LENGTH_S:g} s unless named; "
        f"horizontal EKF error at the fault's start and end (m):",
        "",
        ghead,
        "-" * len(ghead),
    ]
    drifts = {}
    for t in trials:
        if t.header["site"] != "garage" or t.key not in by:
            continue
        rec = by[t.key]
        ok = rec.get("status") == "ok"
        num = lambda k, ok=ok, rec=rec: "-" if not ok or rec.get(k) is None else f"{rec[k]:.3f}"
        outcome = (
            _verdict(rec)
            if not ok or rec["collision"]
            else f"no collision, rmse {rec.get('localization_rmse_m') or 0:.3f} m"
        )
        lines.append(
            f"{t.header['fault']:<33} {t.header['start']:<6} | {outcome:<26.26} | {num('error_at_start_m'):>9} "
            f"{num('error_at_end_m'):>8} {num('drift_mps'):>9} | {_detection(rec)}"
        )
        if (
            ok
            and t.header["fault"].startswith(("lidar blackout", "scan matcher blackout"))
            and rec.get("drift_mps") is not None
        ):
            grade = "consumer" if "consumer IMU" in t.header["fault"] else "tactical"
            drifts.setdefault(grade, []).append(rec["drift_mps"])
    if drifts:
        lines += [
            "",
            "INS-only drift while the lidar or the scan matcher is silent (growth of the horizontal error "
            "over the window / its length): "
            + "; ".join(
                f"{grade} IMU {np.mean(v):+.3f} m per second of blackout (mean of {len(v)}, max {max(v):+.3f})"
                for grade, v in drifts.items()
            )
            + ".",
        ]
    return lines
