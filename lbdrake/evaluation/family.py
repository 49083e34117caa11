"""The scenario family: seed 003's blind corner varied the way a new user would vary it —
junction shape and side, wall setback, lidar preset, agent kind and number, rover speed, a
parked-car occluder, every policy — each case checked against what physics allows.

``CASES`` below is the family; ``family_scenarios()`` turns it into named scenarios (written to
``diagrams/scenario_family.yaml``, which a test keeps equal to this module, so a user can run any
case with ``lbdrake run diagrams/scenario_family.yaml --scenario NAME``). Agents are timed from
the geometry: each reaches the rover's path a set time before the rover's centre reaches the
agent's lane, so that a rover that does not react meets it. ``lbdrake reproduce family`` runs
every case on the sensor stack and on the oracle reference (one trial engine, resumable) and
prints one table with the physics-derived expectation next to the outcome.
"""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np
import yaml

from lbdrake.control.collision_aware_controller import ControllerConfig
from lbdrake.worlds.junction import JunctionConfig, generate

FAMILY_FILE = "scenario_family.yaml"
# When an agent's centre reaches the rover's path, before the rover's centre reaches its lane (s):
# seed 003 condition 3's timing (the RC car arrives first and strikes the rover's side).
LEAD_S = 0.3
# Later agents arrive this much after the one before (s).
FOLLOW_S = 1.5
ROVER_HALF_LENGTH_M = 0.3  # models/rover.sdf: 0.6 m long, body origin at the centre

# Agent kinds: model, speed, half length along its path (models/*.sdf), dynamics.
_RC_DYNAMICS = dict(
    wheelbase_m=0.3,
    cg_to_front_axle_m=0.15,
    max_accel_mps2=4.0,
    max_decel_mps2=4.0,
    dead_time_s=0.02,
    lag_time_constant_s=0.05,
)
AGENT_KINDS = {
    "rc_car": dict(model="package://lbdrake/rc_car.sdf", speed_mps=2.975, half_length_m=0.225, dynamics=_RC_DYNAMICS),
    "rc_car_foam": dict(
        model="package://lbdrake/rc_car.sdf",
        speed_mps=2.975,
        half_length_m=0.225,
        dynamics=_RC_DYNAMICS,
        foam_block=True,
    ),
    "pedestrian": dict(
        model="package://lbdrake/pedestrian.sdf",
        speed_mps=1.4,
        half_length_m=0.15,
        dynamics=dict(wheelbase_m=0.3, cg_to_front_axle_m=0.15, max_accel_mps2=1.5, max_decel_mps2=2.0),
    ),
    "small_car": dict(
        model="package://lbdrake/small_car.sdf",
        speed_mps=4.0,
        half_length_m=1.75,
        dynamics=dict(
            wheelbase_m=2.3,
            cg_to_front_axle_m=1.15,
            max_accel_mps2=2.5,
            max_decel_mps2=6.0,
            dead_time_s=0.3,
            lag_time_constant_s=0.1,
        ),
    ),
}
LIDARS = {
    "VLP-16": dict(preset="VLP-16"),
    "Pandar40": dict(preset="Pandar40"),
    # Forward-looking solid state: 120 deg about the rover's heading.
    "Livox-HAP": dict(preset="Livox-HAP"),
}
# Rover starts: seed 003 condition 3 (front 0.5 m before the corner line) at its 1.2 m/s; faster
# rovers start farther back so that the connected policies have room to react.
ROVER_START_S_M = {1.2: -0.5, 2.0: -3.0, 3.0: -5.0}
X_CORNERS = ["inside", "outside", "far_inside", "far_outside"]


@dc.dataclass(frozen=True)
class FamilyCase:
    name: str
    policy: str
    kind: str = "T"
    side: str = "left"
    setback_m: float = 0.75
    lidar: str = "VLP-16"
    agents: tuple = ("rc_car",)
    rover_speed_mps: float = 1.2
    parked_car: bool = False

    def junction(self) -> dict:
        j = dict(kind=self.kind, hidden_side=self.side, setback_m=self.setback_m)
        if self.kind == "X":
            j.update(far_wall=False, occluded_corners=X_CORNERS, approach_arms=["hidden", "opposite"])
        elif self.kind == "T" and len(self.agents) > 1:
            j.update(approach_arms=["hidden", "opposite"])
        if self.parked_car:
            # Along the inside corner in the hidden arm, as seed 003 figure 3 places one (x 0.05..1.85,
            # models/parked_car.sdf is 1.8 m wide), the agents' lane beside it at x 2.4 (as
            # diagrams/blind_corner.yaml's parked_car_occluder).
            # Given for the left side: the generator mirrors it with the rest of a right-hand junction.
            j["parked_cars"] = [[0.95, self.setback_m + 2.55, 90.0]]
            j["lane_offset_m"] = 2.4
        return j


def _cases() -> list[FamilyCase]:
    all_policies = ("onboard", "onboard_cautious", "connected", "connected_cautious")
    out = [FamilyCase(f"seed003_{p}", p) for p in all_policies]
    variations = [
        ("right_arm", dict(side="right"), ("onboard", "connected_cautious")),
        ("l_junction", dict(kind="L"), ("connected", "onboard_cautious")),
        ("x_junction", dict(kind="X"), ("connected", "connected_cautious")),
        ("setback_0p5", dict(setback_m=0.5), ("onboard", "connected")),
        ("setback_2p0", dict(setback_m=2.0), ("onboard", "connected")),
        ("pandar40", dict(lidar="Pandar40"), ("onboard", "connected")),
        ("livox_hap", dict(lidar="Livox-HAP"), ("onboard", "connected_cautious")),
        ("foam_block", dict(agents=("rc_car_foam",)), ("onboard", "connected")),
        ("pedestrian", dict(agents=("pedestrian",)), ("onboard", "connected")),
        ("small_car", dict(agents=("small_car",)), ("onboard", "connected_cautious")),
        ("two_agents", dict(agents=("rc_car", "pedestrian")), ("connected", "connected_cautious")),
        ("three_agents", dict(agents=("rc_car", "pedestrian", "rc_car")), ("connected",)),
        ("rover_2p0", dict(rover_speed_mps=2.0), ("onboard", "connected")),
        ("rover_3p0", dict(rover_speed_mps=3.0), ("connected", "connected_cautious")),
        ("parked_car", dict(parked_car=True), ("onboard_cautious", "connected")),
    ]
    for tag, fields, policies in variations:
        out += [FamilyCase(f"{tag}_{p}", p, **fields) for p in policies]
    return out


CASES = _cases()


def _arms(case: FamilyCase) -> list[str]:
    """The arm of each agent: the first on the hidden arm, later ones alternating where the
    junction has an opposite arm."""
    arms = []
    for k in range(len(case.agents)):
        arms.append("opposite" if (k % 2 == 1 and case.kind != "L") else "hidden")
    return arms


def _agent_start(case: FamilyCase, k: int, kind: dict, path, rover_start: float, lane_x: float) -> float:
    """Arc length of the agent's front at t = 0 so that its centre reaches the rover's path
    LEAD_S (+ FOLLOW_S per earlier agent) before the rover's centre reaches its lane."""
    t_rover = (lane_x - (rover_start - ROVER_HALF_LENGTH_M)) / case.rover_speed_mps
    t_agent = t_rover - LEAD_S + FOLLOW_S * k
    # Arc length along the agent's path where it crosses the rover's path (y = 0).
    (a, b) = path[0], path[1]
    s_cross = abs(a[1]) / max(abs(b[1] - a[1]) / math.dist(a, b), 1e-9)
    return round(s_cross + kind["half_length_m"] - kind["speed_mps"] * t_agent, 3)


def case_scenario(case: FamilyCase) -> dict:
    g = generate(dc.replace(JunctionConfig(), **case.junction()))
    rover_start = ROVER_START_S_M[case.rover_speed_mps]
    agents = []
    for k, (kind_name, arm) in enumerate(zip(case.agents, _arms(case))):
        kind = AGENT_KINDS[kind_name]
        path = g.agent_paths[arm]
        agent = dict(
            name=f"{kind_name}_{k + 1}" if len(case.agents) > 1 else kind_name,
            model=kind["model"],
            arm=arm,
            speed_mps=kind["speed_mps"],
            dynamics=dict(kind["dynamics"]),
        )
        if arm == "opposite":
            # Traffic from the opposite arm keeps to its own lane (the one as far from the far
            # side as the hidden arm's is from the near side), not head-on into the first agent.
            far_x = g.config.cross_road_width_m - path[0][0]
            path = [[far_x, p[1]] for p in path]
            del agent["arm"]
            agent["path"] = path
        agent["start_s_m"] = _agent_start(case, k, kind, path, rover_start, path[0][0])
        if kind.get("foam_block"):
            agent["foam_block"] = True
        agents.append(agent)
    return dict(
        world="junction",
        junction=case.junction(),
        policy=case.policy,
        perception_source="sensors",
        localization="ekf",
        seed=1000 + CASES.index(case) if case in CASES else 1000,
        ego=dict(start_s_m=rover_start, cruise_speed_mps=case.rover_speed_mps, lidars=[dict(LIDARS[case.lidar])]),
        agents=agents,
        simulation=dict(duration_s=10.0, end_when_junction_cleared=True),
    )


def family_scenarios() -> dict:
    return {c.name: case_scenario(c) for c in CASES}


def family_yaml() -> str:
    head = (
        "# The scenario family (lbdrake/evaluation/family.py writes this file; a test keeps them equal).\n"
        "# Run one case: lbdrake run diagrams/scenario_family.yaml --scenario NAME\n"
        "# Run all and check them against physics: lbdrake reproduce family\n"
    )
    return head + yaml.safe_dump(family_scenarios(), sort_keys=False, default_flow_style=None, width=110)


# ---------------------------------------------------------------------------------------------
# Running the family: each case on the sensor stack and on the oracle reference.

# The rover must clear the junction within this long of the last agent leaving the conflict zone
# (unless caution must hold it: nothing can vouch for the hidden lane).
CLEAR_AFTER_S = 3.0
# The controller's safety distance, for records that do not carry their run's.
SAFETY_DISTANCE_M = ControllerConfig().safety_distance_m


def family_measure(result) -> dict:
    """What the family's checks need beyond the outcome: reactions to ghosts (a command for an
    obstacle with no body behind it), and when the last agent left the rover's path."""
    from lbdrake.control.collision_aware_controller import Mode
    from lbdrake.sim.outcome import RunLog, name_threat

    built, log = result.built, RunLog.of(result.series)
    reacting = [int(i) for i in range(len(log.ts)) if log.status.mode[i] >= Mode.SLOW and log.status.threat_id[i] >= 0]
    ghosts = sum(1 for i in reacting if name_threat(built, log, i) is None)
    exits = []
    for agent in built.agents:
        ta, xa = result.series[f"{agent.name}_state"]
        reach = built.ego.half_width + math.hypot(agent.half_length, agent.half_width)
        inside = [k for k in range(len(ta)) if abs(built.ego.path.project((xa[0, k], xa[1, k]))[1]) <= reach]
        exits.append(float(ta[inside[-1]]) if inside else 0.0)
    last_exit = max(exits) if exits else 0.0
    cfg = built.scenario.controller
    return dict(
        ghost_reactions=ghosts,
        reacting_samples=len(reacting),
        last_agent_exit_s=last_exit,
        drive_to_clear_s=_drive_to_clear_s(result, last_exit),
        # The run's own controller settings, for the checks (a user's family may change them).
        safety_distance_m=cfg.safety_distance_m,
        resume_clear_s=cfg.resume_clear_s,
    )


def _drive_to_clear_s(result, t: float) -> float | None:
    """The least time the rover needs from its state at ``t`` to clear the junction (its rear past
    every approach's conflict point by JUNCTION_CLEAR_M) under its own speed law: the response
    time (dead time, lag, a control period), then the controller's speed loop, accel =
    min(comfort, speed_gain x (cruise - v)) within the vehicle's limit -- what no controller
    with these comfort settings can beat."""
    from lbdrake.control.stages import response_time_s
    from lbdrake.sim.outcome import JUNCTION_CLEAR_M

    built = result.built
    s, approaches = built.scenario, built.scenario.occlusion_approaches
    if not approaches or s.ego.cruise_speed_mps <= 0:
        return None
    te, xe = result.series["ego_state"]
    k = min(int(np.searchsorted(te, t)), len(te) - 1)
    path = built.ego.path
    need = max(path.project(a.lane[0])[0] + JUNCTION_CLEAR_M for a in approaches) - (
        path.project((xe[0, k], xe[1, k]))[0] - built.ego.rear_length
    )
    cfg, v = s.controller, float(math.hypot(xe[3, k], xe[4, k]))
    a_max = min(cfg.comfort_accel_mps2, s.ego.dynamics.max_accel_mps2)
    elapsed = response_time_s(s.ego.dynamics, cfg)
    need -= v * elapsed
    dt = 1e-3
    while need > 0:
        v += dt * min(a_max, cfg.speed_gain_per_s * (s.ego.cruise_speed_mps - v))
        need -= v * dt
        elapsed += dt
    return elapsed


def family_trials(cases=None, file: str | None = None) -> list:
    """Trial specs: every case twice, on its sensor stack and on the oracle reference."""
    from lbdrake.evaluation.trials import Trial
    from lbdrake.paths import DIAGRAMS_DIR

    file = file or str(DIAGRAMS_DIR / FAMILY_FILE)
    out = []
    for case in cases or CASES:
        for stack, overrides in (
            ("sensors", ()),
            ("oracle", ("perception_source: oracle", "localization: ground_truth")),
        ):
            out.append(
                Trial(
                    key=f"{stack}/{case.name}",
                    file=file,
                    scenario=case.name,
                    overrides=overrides,
                    header=dict(case=case.name, stack=stack, policy=case.policy),
                    measure=family_measure,
                )
            )
    return out


def outcome_class(rec: dict) -> str:
    if rec.get("status") != "ok":
        return "error"
    if rec["collision"]:
        return "collision"
    if rec.get("junction_clear_s") is not None:
        return "cleared"
    return "held"


def clear_allowed_s(rec: dict) -> float:
    """How soon after the last agent left the rover must have cleared the junction: CLEAR_AFTER_S,
    or, where merely driving through from where it waited takes longer than that allows (it
    stopped short, at rest), that drive plus the controller's resume hysteresis (the run's
    resume_clear_s: the risk must stay away that long before it speeds up) -- 3 s is then
    physically impossible."""
    drive = rec.get("drive_to_clear_s")
    if drive is None:
        return CLEAR_AFTER_S
    return max(CLEAR_AFTER_S, drive + rec.get("resume_clear_s", ControllerConfig().resume_clear_s))


def check_case(case: FamilyCase, rec: dict, expectation: dict | None) -> list[str]:
    """The family's checks for one sensor-stack run; an empty list means it passed."""
    problems = []
    if rec.get("status") != "ok":
        return [f"error: {rec.get('error')}"]
    avoidable = _avoidable(expectation)
    if rec["collision"] and avoidable:
        problems.append(f"avoidable collision with {rec['collision_with']}")
    if rec["collision"] and case.policy == "connected_cautious":
        problems.append("connected_cautious collided")
    if not rec["collision"] and rec.get("junction_clear_s") is None:
        if rec["end_reason"] != "held by caution":
            problems.append(f"did not clear the junction (ended by {rec['end_reason']})")
    elif rec.get("junction_clear_s") is not None and rec["junction_clear_s"] > rec[
        "last_agent_exit_s"
    ] + clear_allowed_s(rec):
        problems.append(
            f"cleared {rec['junction_clear_s'] - rec['last_agent_exit_s']:.1f} s after the last agent left "
            f"(allowed {clear_allowed_s(rec):.1f} s)"
        )
    if rec.get("ghost_reactions"):
        problems.append(f"{rec['ghost_reactions']} control periods reacted to ghosts")
    stop_feasible = expectation is not None and any(e.stop_feasible for e in expectation.agents)
    gap = rec.get("min_gap_m")
    if (
        stop_feasible
        and not rec["collision"]
        and gap is not None
        and gap < rec.get("safety_distance_m", SAFETY_DISTANCE_M)
    ):
        problems.append(f"min gap {gap:.2f} m < the controller's safety distance where stopping short was feasible")
    return problems


def run_family(out, cases=None, jobs: int = 2, progress=print) -> list[dict]:
    """Runs (or resumes) the family's trials into ``out`` (one JSON file per trial)."""
    from pathlib import Path

    from lbdrake.evaluation.trials import InProcess, ProcessPool, run_into_folder

    executor = InProcess() if jobs <= 1 else ProcessPool(jobs)
    return run_into_folder(
        family_trials(cases),
        Path(out),
        executor,
        progress,
        lambda done: f"{done.trial.key}: {done.record.get('error') or outcome_class(done.record)}",
    )


def _summary(exp) -> str:
    return (getattr(exp, "summary", None) or "-") if exp is not None else "-"


def _avoidable(exp) -> bool:
    return True if exp is None else bool(getattr(exp, "avoidable", True))


def format_family(records: list[dict], expectations: dict) -> tuple[str, dict]:
    """The family table and its totals. ``expectations``: case name -> physics expectation."""
    by = {(r["stack"], r["case"]): r for r in records}
    head = (
        f"{'case':<28} {'policy':<18} {'expected (physics)':<30} | {'sensors':<10} {'min gap':>7} "
        f"{'clear s':>7} | {'oracle':<10} | checks"
    )
    lines = [head, "-" * len(head)]
    totals = dict(
        cases=0,
        passed=0,
        avoidable_collisions=0,
        permanent_stops=0,
        ghost_reactions=0,
        agree=0,
        compared=0,
        impossible=0,
    )
    for case in CASES:
        rec, ref = by.get(("sensors", case.name)), by.get(("oracle", case.name))
        if rec is None:
            continue
        exp = expectations.get(case.name)
        problems = check_case(case, rec, exp)
        totals["cases"] += 1
        totals["passed"] += not problems
        totals["avoidable_collisions"] += any(p.startswith("avoidable collision") for p in problems)
        totals["permanent_stops"] += any(p.startswith("did not clear") for p in problems)
        totals["ghost_reactions"] += int(rec.get("ghost_reactions") or 0)
        totals["impossible"] += not _avoidable(exp)
        if ref is not None:
            totals["compared"] += 1
            totals["agree"] += outcome_class(ref) == outcome_class(rec)
        gap = rec.get("min_gap_m")
        clear = rec.get("junction_clear_s")
        lines.append(
            f"{case.name:<28} {case.policy:<18} {_summary(exp):<30.30} | "
            f"{outcome_class(rec):<10} {'-' if gap is None else f'{gap:.2f}':>7} "
            f"{'-' if clear is None else f'{clear:.2f}':>7} | "
            f"{outcome_class(ref) if ref else '-':<10} | {'ok' if not problems else '; '.join(problems)}"
        )
    lines.append("")
    disagreements = [
        disagreement(case, by[("sensors", case.name)], by[("oracle", case.name)], expectations.get(case.name))
        for case in CASES
        if ("sensors", case.name) in by
        and ("oracle", case.name) in by
        and outcome_class(by[("sensors", case.name)]) != outcome_class(by[("oracle", case.name)])
    ]
    if disagreements:
        lines += ["Oracle/sensor disagreements:"] + [f"  {d}" for d in disagreements] + [""]
    lines.append(
        f"{totals['passed']}/{totals['cases']} cases pass every check; avoidable collisions "
        f"{totals['avoidable_collisions']}; permanent stops {totals['permanent_stops']}; control periods "
        f"reacting to ghosts {totals['ghost_reactions']}; physically unavoidable cases {totals['impossible']}; "
        f"oracle/sensor outcome agreement {totals['agree']}/{totals['compared']}."
    )
    return "\n".join(lines), totals


def disagreement(case: FamilyCase, rec: dict, ref: dict, exp) -> str:
    """One line: how the sensor stack and the oracle reference came apart in a case, and why --
    when each first had the agent, and when each braked."""

    def at(v):
        return "never" if v is None else f"{v:.2f} s"

    first = lambda r: min(
        [
            v
            for v in (r.get("onboard_found_s"), r.get("pole_camera_found_s"), r.get("threat_first_observable_s"))
            if v is not None
        ],
        default=None,
    )
    why = "physically unavoidable: the outcome turns on the timing, " if not _avoidable(exp) else ""
    return (
        f"{case.name}: sensors {outcome_class(rec)}, oracle {outcome_class(ref)} -- {why}first had the agent: "
        f"sensors {at(first(rec))}, oracle {at(first(ref))}; braked: sensors {at(rec.get('brake_onset_s'))} "
        f"({rec.get('brake_cause') or '-'}), oracle {at(ref.get('brake_onset_s'))} ({ref.get('brake_cause') or '-'})"
    )


def expectations(cases=None) -> dict:
    """Case name -> what physics allows (lbdrake/analysis/feasibility.py): whether the collision is
    avoidable from the first possible observation, by stopping short or by clearing, and why."""
    from lbdrake.analysis.feasibility import expect_case
    from lbdrake.paths import DIAGRAMS_DIR
    from lbdrake.scenario import load_scenario

    out = {}
    for case in cases or CASES:
        out[case.name] = expect_case(load_scenario(DIAGRAMS_DIR / FAMILY_FILE, case.name))
    return out
