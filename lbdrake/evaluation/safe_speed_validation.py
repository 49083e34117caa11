"""lbdrake safe-speed --validate N: the analysis' safe speed checked in closed loop.

The runs' rover holds one cruise speed c, so the claim under test is about constant speeds,
from the same caution computation (control/caution.py) with no margin (the rover stops short of
the agent's lane itself; the cautious controller keeps its ``caution_margin_m`` on top): at
every position, a rover holding c either stops short from the moment it could know of the
agent or gets through before the agent could arrive. ``constant_speed_band`` is the lowest band
of such speeds [c_lo, v*]. The claim: a rover at 0.9 v* never collides; at 1.2 v* the analysis
predicts a collision wherever it can neither stop short nor get through, and the table counts how
often one happens (the analysis errs on the safe side: README "Safe speed"). (Standing still is
always safe; holding a slow speed near the lane is not: the band starts above 0.)

Each policy's sensors are driven by its reactive variant (onboard, connected: they brake on what
they detect and apply no speed limit of their own) at a constant cruise speed c. Worst-case
timings come from the analysis: at N positions s_k along the approach the agent's front waits
just beyond what the sensors vouch for of its lane (``seen``) at the moment the rover's body
passes s_k, moving at its design speed. The positions are those where c is unsafe (neither
stop short nor through, margin 0), spread over that stretch; where c is safe everywhere, those
where it comes closest. Each run's prediction is the analysis' verdict there; the table counts
collisions against predictions. For the connected policy the pole camera's output freezes so
that its data is as old as caution allows (``v2i_fresh_s``) as the rover passes s_k and nothing
newer comes: the data age the analysis counts (a live link's data is younger, and it would
report the agent). Where the rover gets through wherever the agent could appear (the pole camera
vouches for enough of the lane) the positions nearest the lane are timed: an agent already
inside the vouched lane when the run starts is not the analysis' case (it would have been seen
before). Where no constant speed is safe the runs are at the scenario's cruise speed, and where
the band reaches the search's cap, at 0.9 and 1.2 x the cap.

Runs are sensor-level trials (evaluation/trials.py), one JSON file each under
``<out>/validation/``, so a stopped validation resumes."""

from __future__ import annotations

import csv
import dataclasses as dc
import math
from pathlib import Path

import numpy as np

from lbdrake.analysis.safe_speed import MAX_SPEED_MPS, SPEED_STEP_MPS, Profile, limits_at
from lbdrake.control.path import Path as PolylinePath
from lbdrake.errors import ScenarioError
from lbdrake.evaluation.trials import InProcess, ProcessPool, Trial, run_into_folder

FACTORS = (0.9, 1.2)
# The agent's front waits this far beyond the lane the sensors vouch for (m).
HIDDEN_BY_M = 0.05
# The rover cruises this long before the first timed position, so its sensors and tracks run.
RUN_UP_S = 1.5
# Simulated time after the rover's front would reach the conflict point at cruise (s).
AFTER_CONFLICT_S = 4.0


@dc.dataclass(frozen=True)
class Timing:
    """One validation run: the policy driven, its cruise speed and what it is (``label``), the
    timed position and the analysis' verdict there."""

    policy: str
    agent: str
    label: str
    speed_mps: float
    s_m: float
    seen_m: float
    predicted_collision: bool
    ego_start_s_m: float
    agent_start_s_m: float
    duration_s: float
    # Connected: when the pole camera's output freezes (its data then ages from its last frame),
    # so that it is as old as caution allows (v2i_fresh_s) as the rover passes s_m and nothing
    # newer comes: the case the analysis counts. Negative: no freeze.
    camera_frozen_from_s: float = -1.0


def constant_speed_band(p: Profile, conflict_s, rover) -> tuple[float, float]:
    """(slowest, fastest) of the lowest band of constant cruise speeds that are safe at every
    position of the profile, margin 0: at each, a rover holding the speed either stops short of
    the agent's lane from the moment it could know of the agent, or gets through before it could
    arrive (0, 0: no safe speed; the fastest is the search's cap where the band reaches it)."""
    speeds = np.arange(SPEED_STEP_MPS, MAX_SPEED_MPS + 1e-9, SPEED_STEP_MPS)
    safe = np.array([not np.any(_verdicts(p, conflict_s, rover, float(c)) > 0) for c in speeds])
    if not safe.any():
        return 0.0, 0.0
    lo = int(np.argmax(safe))
    hi = lo + (int(np.argmin(safe[lo:])) if not safe[lo:].all() else len(speeds) - lo) - 1
    return float(speeds[lo]), float(speeds[hi])


def _verdicts(p: Profile, conflict_s, rover, speed: float) -> np.ndarray:
    """Per position: how much faster than safe ``speed`` is (> 0: neither stop short nor through,
    margin 0), and a negative slack where it is safe (-inf: it gets through); NaN where the rover
    is committed or past."""
    phantom = p.agent.phantom
    rover = dc.replace(rover, cruise_mps=0.0)  # it holds its speed: no faster to get through
    out = np.full(len(p.s), np.nan)
    for k in range(len(p.s)):
        D = np.asarray(conflict_s) - (p.s[k] + rover.half_length_m)
        lims = limits_at(
            D, p.seen_m[k], speed, rover, phantom, 0.0, None if p.detection_s is None else p.detection_s[k]
        )
        stops = [lim.speed_mps for lim in lims if lim.binding == "stop short"]
        if stops:
            out[k] = speed - min(stops)
        elif any(lim.binding == "through" for lim in lims):
            out[k] = -math.inf
    return out


def _positions(excess: np.ndarray, n: int) -> list[int]:
    """The n timed positions: spread over where the speed is unsafe, else where it comes closest."""
    unsafe = np.flatnonzero(excess > 0)
    if len(unsafe):
        pick = np.unique(np.round(np.linspace(0, len(unsafe) - 1, min(n, len(unsafe)))).astype(int))
        return [int(unsafe[i]) for i in pick]
    ok = np.flatnonzero(~np.isnan(excess))  # -inf: it gets through there; the nearest the lane last
    order = sorted(ok, key=lambda k: (-excess[k], -k))
    return [int(k) for k in order[:n]]


def _speeds(v_phys: float, cruise: float, factors=FACTORS) -> list[tuple[str, float]]:
    if v_phys < 0.005:
        return [(f"no safe speed: at the scenario's {cruise:g} m/s", cruise)]
    base = min(v_phys, MAX_SPEED_MPS)
    name = "cap" if v_phys >= MAX_SPEED_MPS - 1e-9 else "v*"
    return [(f"{f:g} {name}", round(f * base, 3)) for f in factors]


def _agent_crossing(scenario, conflict_points) -> tuple[int, float]:
    """The approach the scenario's agent comes down (its path nearest a conflict point) and the
    arc length along its path where it crosses the rover's."""
    path = PolylinePath(scenario.agents[0].path)
    proj = [path.project(p) for p in conflict_points]
    j = int(np.argmin([abs(lat) for _, lat in proj]))
    return j, float(proj[j][0])


def timings(policy: str, p: Profile, info: dict, n: int, factors=FACTORS, band=None) -> list[Timing]:
    """The worst-case timings of one policy's profile for the scenario's agent, at ``factors`` x
    its limit (the top of ``band``, constant_speed_band's, computed when not given)."""
    s, rover = info["scenario"], info["rover"]
    conflicts = [a.lane[0] for a in s.occlusion_approaches]
    j, s_cross = _agent_crossing(s, conflicts)
    _, site = band if band is not None else constant_speed_band(p, info["conflict_s"], rover)
    out = []
    for label, c in _speeds(site, s.ego.cruise_speed_mps, factors):
        excess = _verdicts(p, info["conflict_s"], rover, c)
        ks = _positions(excess, n)
        if not ks:  # committed or past everywhere: nothing to time
            continue
        front0 = min(s.ego.start_s_m, float(p.s[min(ks)]) + rover.half_length_m - c * RUN_UP_S)
        t_conflict = (info["conflict_s"][j] - front0) / c
        common = dict(policy=policy, agent=p.agent.name, label=label, speed_mps=c, ego_start_s_m=round(front0, 4))
        common["duration_s"] = round(t_conflict + AFTER_CONFLICT_S, 2)
        age = info["coverage"].camera_age_s if info["coverage"].camera_coverage_m else math.inf
        for k in ks:
            t_k = (float(p.s[k]) + rover.half_length_m - front0) / c
            seen = float(p.seen_m[k, j])
            frozen = round(max(t_k - age, 0.0), 4) if math.isfinite(age) else -1.0
            agent0 = s_cross - seen - HIDDEN_BY_M - s.agents[0].speed_mps * t_k
            out.append(
                Timing(
                    **common,
                    s_m=float(p.s[k]),
                    seen_m=seen,
                    predicted_collision=bool(excess[k] > 0),
                    agent_start_s_m=round(agent0, 4),
                    camera_frozen_from_s=frozen,
                )
            )
    return out


def check_validation(scenario) -> None:
    """Bad input for --validate, before anything runs: it times the scenario's one agent."""
    if len(scenario.agents) != 1:
        raise ScenarioError(
            f"safe-speed --validate: field 'agents': the validation times one agent against the rover; "
            f"the scenario has {len(scenario.agents)}"
        )
    if scenario.agents[0].profile.kind != "constant":
        raise ScenarioError(
            "safe-speed --validate: field 'agents[0].profile.kind': the worst case is timed for an agent "
            f"at its design speed throughout (constant), got '{scenario.agents[0].profile.kind}'"
        )
    if scenario.faults:
        raise ScenarioError(
            "safe-speed --validate: field 'faults': the validation times the pole camera's freeze itself "
            f"(the worst data age); the scenario has {len(scenario.faults)} faults of its own"
        )


def trial_of(t: Timing, file, name: str, overrides) -> Trial:
    key = f"{t.policy}_{t.agent}_{t.speed_mps:.3f}_{t.s_m:+.3f}".replace(".", "p")
    frozen = []
    if t.camera_frozen_from_s >= 0:
        key += "_frozen"
        # The reactive variant stays reactive: its own caution would take over once the link is
        # silent for v2i_lost_s; here nothing but its detections may slow it.
        frozen = [
            f"faults: [{{target: pole_camera, kind: freeze, start_s: {t.camera_frozen_from_s}}}]",
            f"controller.v2i_lost_s: {t.duration_s + 1.0}",
        ]
    sets = [
        *overrides,
        f"policy: {t.policy}",
        "perception_source: sensors",
        f"ego.cruise_speed_mps: {t.speed_mps}",
        f"ego.start_s_m: {t.ego_start_s_m}",
        f"agents[0].start_s_m: {t.agent_start_s_m}",
        f"simulation.duration_s: {t.duration_s}",
        "simulation.end_when_junction_cleared: true",
        *frozen,
    ]
    return Trial(key, str(file), name, tuple(sets), dc.asdict(t))


def run_validation(file, name: str, overrides, profiles, infos, n: int, out: Path, jobs: int, progress=print):
    """Runs (or resumes) the validation; returns its summary lines and the paths written."""
    check_validation(next(iter(infos.values()))["scenario"])
    plan, limits = [], []
    for p in profiles:
        info = infos[p.policy]
        if p.agent.name == info["scenario"].agents[0].name:
            lo, hi = constant_speed_band(p, info["conflict_s"], info["rover"])
            plan += timings(p.policy, p, info, n, band=(lo, hi))
            margin = info["scenario"].controller.caution_margin_m
            band = f"safe constant speeds {lo:.2f} to {hi:.2f} m/s" if hi > 0 else "no safe constant speed"
            limits.append(
                f"{p.policy:<10} {p.agent.name}: {band} (v* {p.cruise_limit()[0]:.2f} m/s with the "
                f"{margin:g} m caution margin, stopping and going again)"
            )
    trials = [trial_of(t, file, name, overrides) for t in plan]
    executor = InProcess() if jobs <= 1 else ProcessPool(jobs)
    records = run_into_folder(trials, out / "validation", executor, progress, _describe)
    path = out / "validation.csv"
    _write_csv(path, records)
    return limits + format_table(records), [path]


def _describe(done) -> str:
    r = done.record
    if r.get("status") != "ok":
        return f"{done.trial.key}: {r.get('error')}"
    said = "collision predicted" if r["predicted_collision"] else "no collision predicted"
    return f"{done.trial.key}: {'collision' if r['collision'] else 'no collision'} ({said})"


COLUMNS = (
    "policy",
    "agent",
    "label",
    "speed_mps",
    "s_m",
    "seen_m",
    "predicted_collision",
    "status",
    "collision",
)


def _write_csv(path: Path, records: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[*COLUMNS, "min_gap_m", "error"], extrasaction="ignore")
        w.writeheader()
        w.writerows(records)


def format_table(records: list[dict]) -> list[str]:
    """Per policy, agent and speed: runs, collisions, and collisions the analysis predicted."""
    groups: dict = {}
    for r in records:
        groups.setdefault((r["policy"], r["agent"], r["label"], r["speed_mps"]), []).append(r)
    lines = [f"{'policy':<10} {'agent':<12} {'speed':<34} {'runs':>4} {'collided':>8} {'predicted':>9} agree"]
    for (policy, agent, label, v), rs in groups.items():
        ok = [r for r in rs if r.get("status") == "ok"]
        hit = sum(bool(r["collision"]) for r in ok)
        said = sum(bool(r["predicted_collision"]) for r in ok)
        agree = sum(bool(r["collision"]) == bool(r["predicted_collision"]) for r in ok)
        failed = f" ({len(rs) - len(ok)} failed)" if len(ok) < len(rs) else ""
        lines.append(
            f"{policy:<10} {agent:<12} {f'{label} = {v:.2f} m/s':<34} {len(ok):>4} {hit:>8} {said:>9} "
            f"{agree}/{len(ok)}{failed}"
        )
    return lines
