"""Runs a built scenario: simulate, detect the end of the run, compute the outcome, write files."""

from __future__ import annotations

import dataclasses as dc
import json
import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from lbdrake.builder import BuiltScenario, build
from lbdrake.control.collision_aware_controller import ControllerStatus, Mode, ThreatMarker
from lbdrake.comms.v2i_link import V2iStats
from lbdrake.estimation.ekf import EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics
from lbdrake.sim.collision_monitor import Contact
from lbdrake.scenario import Scenario
from lbdrake.vehicle.vehicle_forces import stopping_distance

STANDSTILL_SPEED = 0.02
# The junction is cleared when the rover's rear is this far past the hidden lane's conflict point.
JUNCTION_CLEAR_M = 0.5


@dc.dataclass
class Outcome:
    scenario: str
    policy: str
    perception_source: str
    seed: int
    collision: bool
    collision_with: str | None
    collision_speed_mps: float | None
    stopped: bool
    min_gap_m: float | None
    stop_gap_m: float | None
    threat: str | None
    threat_first_observable_s: float | None
    slow_onset_s: float | None
    brake_onset_s: float | None
    brake_cause: str | None
    response_time_s: float | None
    braking_distance_m: float | None
    ego_speed_at_brake_mps: float | None
    sim_time_s: float
    wall_time_s: float
    real_time_factor: float
    end_reason: str
    localization: str = "ground_truth"
    localization_rmse_m: float | None = None       # horizontal, EKF vs truth
    heading_rmse_deg: float | None = None
    scan_matches_accepted: int | None = None
    scan_matches_rejected: int | None = None       # by the matcher's own gates
    scan_matches_gated: int | None = None          # by the EKF's Mahalanobis gate
    # When the rover's rear had passed the first hidden approach's lane (0.5 m beyond its
    # conflict point): the time to clear the junction.
    junction_clear_s: float | None = None
    v2i_sent: int | None = None
    v2i_delivered: int | None = None
    v2i_lost: int | None = None
    v2i_stale: int | None = None
    # Seed 003 table 2's events for the threat: first reported by the rover's own sensors
    # (lidar + stereo) and by the pole camera over V2I, and when it was in front of the rover
    # (its footprint on the rover's path, ahead of the rover's front), with the rover's speed.
    onboard_found_s: float | None = None
    camera_found_s: float | None = None
    pole_camera_found_s: float | None = None      # first tracked by the pole camera, before the link
    in_front_s: float | None = None
    ego_speed_at_found_mps: float | None = None
    ego_speed_at_in_front_mps: float | None = None
    ego_speed_at_reaction_mps: float | None = None
    # "first report" (reaction - first report by any channel) or "stopping envelope" (brake
    # command - when braking became necessary by ground truth, for an obstacle at rest).
    response_basis: str | None = None
    gap_at_brake_m: float | None = None            # true gap to the brake cause at brake onset

    def to_json(self) -> dict:
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v
        return {k: clean(v) for k, v in dc.asdict(self).items()}


@dc.dataclass
class RunResult:
    outcome: Outcome
    series: dict          # name -> (times, data rows)
    built: BuiltScenario


def simulate(scenario: Scenario, name: str = "scenario", meshcat=None, record: bool = False,
             realtime_rate: float = 0.0) -> RunResult:
    built = build(scenario, meshcat=meshcat)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    built.set_initial_conditions(context)
    monitor_context = built.monitor.GetMyContextFromRoot(context)
    ego_context = built.plant.GetMyContextFromRoot(context)
    status_context = built.controller.GetMyContextFromRoot(context)
    contact_port = built.monitor.GetOutputPort("contact")
    state_port = built.plant.get_state_output_port(built.ego.instance)
    status_port = built.controller.GetOutputPort("status")
    end = {"reason": "duration", "contact": None}
    since = {}                     # end reason -> when its condition began to hold
    caution_standstill_s = scenario.simulation.end_after_caution_standstill_s
    standstill_s = scenario.simulation.end_after_standstill_s
    s_junction = None
    if scenario.simulation.end_when_junction_cleared and scenario.occlusion_approaches:
        s_junction = built.ego.path.project(scenario.occlusion_approaches[0].lane[0])[0] + JUNCTION_CLEAR_M

    # The monitor runs after every step of every event source (plant, lidar slices, cameras...).
    # Contact can change only when the plant steps; the end rules are checked at the
    # controller's rate (they are about seconds-long holds and a 5 cm margin).
    checked_step = -1
    next_rules = 0.0
    plant_dt = scenario.simulation.plant_time_step_s
    rules_dt = 1.0 / scenario.controller.rate_hz

    def monitor(root_context):
        nonlocal checked_step, next_rules
        t = root_context.get_time()
        step = int(t / plant_dt + 1e-6)          # the plant step whose state this is
        if step == checked_step:
            return EventStatus.Succeeded()
        checked_step = step
        c = Contact(contact_port.Eval(monitor_context))
        if c.in_contact > 0.5:
            end.update(reason="collision", contact=(t, int(c.other), float(c.relative_speed_mps)))
            return EventStatus.ReachedTermination(built.diagram, "collision")
        if t < next_rules:
            return EventStatus.Succeeded()
        next_rules = t + 0.999 * rules_dt
        x = state_port.Eval(ego_context)
        speed = math.hypot(x[3], x[4])
        if s_junction is not None and built.ego.path.project(x[:2])[0] - built.ego.rear_length >= s_junction + 0.05:
            end["reason"] = "junction cleared"
            return EventStatus.ReachedTermination(built.diagram, "junction cleared")
        status = ControllerStatus(status_port.Eval(status_context))
        still = speed < STANDSTILL_SPEED
        # A stop that has lasted, for an obstacle that does not move (the far wall, a parked
        # car), ends the run; a stop for a moving agent waits for it to pass. So does a rover
        # held by caution alone (nothing can vouch for the hidden lane: it would wait for ever).
        for reason, holds, duration in (
                ("stopped", still and status.mode >= Mode.STOP and status.threat_stays > 0.5, standstill_s),
                ("held by caution", caution_standstill_s > 0 and still and int(status.threat_id) == ThreatMarker.CAUTION,
                 caution_standstill_s)):
            if not holds:
                since.pop(reason, None)
            elif t - since.setdefault(reason, t) >= duration:
                end["reason"] = reason
                return EventStatus.ReachedTermination(built.diagram, reason)
        return EventStatus.Succeeded()

    simulator.set_monitor(monitor)
    simulator.set_target_realtime_rate(realtime_rate)
    if record and built.visualizer is not None:
        built.visualizer.StartRecording(False)
    simulator.Initialize()
    wall0 = time.perf_counter()
    simulator.AdvanceTo(scenario.simulation.duration_s)
    wall = time.perf_counter() - wall0
    if record and built.visualizer is not None:
        built.visualizer.StopRecording()
        built.visualizer.PublishRecording()
    series = {k: (log.FindLog(context).sample_times().copy(), log.FindLog(context).data().copy())
              for k, log in built.loggers.items()}
    first_observed = built.perception.GetOutputPort("first_observed_s").Eval(
        built.perception.GetMyContextFromRoot(context)).copy()
    found = (built.detections.first_found(built.detections.GetMyContextFromRoot(context))
             if built.detections is not None else {})
    outcome = compute_outcome(built, series, end, context.get_time(), wall, name, first_observed, found)
    return RunResult(outcome, series, built)


def compute_outcome(built: BuiltScenario, series: dict, end: dict, t_end: float, wall: float,
                    name: str, first_observed: np.ndarray, found: dict | None = None) -> Outcome:
    s = built.scenario
    t, x = series["ego_state"]
    speed = np.hypot(x[3], x[4])
    ts, status_rows = series["controller_status"]
    status = ControllerStatus(status_rows)
    tc, cmd = series["controller_command"]
    tg, gaps = series["gaps"]
    names = built.perception.target_names

    collision = end["reason"] == "collision"
    collision_with = collision_speed = None
    t_stop_limit = t_end
    if collision:
        t_c, other, rel = end["contact"]
        collision_with = built.monitor.other_names[other]
        collision_speed = rel
        t_stop_limit = t_c

    # The threat: the first agent the rover could observe (else the first agent).
    dyn_names = built.perception.dynamic_target_names
    threat = first_obs = None
    for k, n in enumerate(dyn_names):
        if math.isfinite(first_observed[k]) and (first_obs is None or first_observed[k] < first_obs):
            threat, first_obs = n, float(first_observed[k])
    if threat is None and dyn_names:
        threat = dyn_names[0]

    # Brake onset: the first control period that commanded a stop (slowing down is reported
    # separately as slow onset).
    slowing = np.flatnonzero(status.mode == Mode.SLOW)
    slow_onset = float(ts[slowing[0]]) if len(slowing) else None
    braking = np.flatnonzero((status.mode >= Mode.STOP) & (cmd[0] <= -s.controller.brake_onset_decel_mps2))
    brake_onset = brake_cause = None
    braking_distance = v_brake = None
    stopped = False
    stop_gap = None
    if len(braking):
        i = braking[0]
        brake_onset = float(ts[i])
        brake_cause = _name_threat(built, series, status, i)
        k0 = int(np.searchsorted(t, brake_onset))
        v_brake = float(speed[min(k0, len(speed) - 1)])
        after = np.flatnonzero((t >= brake_onset) & (speed < STANDSTILL_SPEED) & (t <= t_stop_limit))
        if len(after) and not collision:
            k1 = after[0]
            stopped = True
            braking_distance = float(np.sum(np.hypot(np.diff(x[0, k0:k1 + 1]), np.diff(x[1, k0:k1 + 1]))))
            others = built.monitor.other_names
            if brake_cause in others:
                k_gap = min(int(np.searchsorted(tg, t[k1])), gaps.shape[1] - 1)
                stop_gap = float(gaps[others.index(brake_cause), k_gap])
    # Response time counts from the first moment the threat was observable to the first
    # reaction to it (slowing down or braking).
    t_react = None
    if threat is not None:
        reacting = np.flatnonzero(status.mode >= Mode.SLOW)
        for i in reacting:
            if _name_threat(built, series, status, i) == threat:
                t_react = float(ts[i])
                break

    def speed_at(tq):
        return None if tq is None else float(speed[min(int(np.searchsorted(t, tq)), len(speed) - 1)])

    events = {}
    agent_names = [v.name for v in built.agents]
    if threat in agent_names:
        a = agent_names.index(threat)
        for key, channel in (("onboard_found_s", "lidar"), ("camera_found_s", "v2i"),
                             ("pole_camera_found_s", "pole_camera")):
            tf = (found or {}).get(channel, [math.inf] * len(agent_names))[a]
            events[key] = tf if math.isfinite(tf) else None
        events["in_front_s"] = _in_front_time(built, series, built.agents[a])
        events["ego_speed_at_found_mps"] = speed_at(events["onboard_found_s"])
        events["ego_speed_at_in_front_mps"] = speed_at(events["in_front_s"])
    events["ego_speed_at_reaction_mps"] = speed_at(t_react)
    # Response time: from the first moment the threat was observable (oracle), or, with sensor
    # perception, first reported by any channel (seed 003: "reaction after found"), to the
    # first reaction to it (slowing down or braking).
    t_known = first_obs
    if s.perception_source == "sensors":
        reported = [events.get(k) for k in ("onboard_found_s", "pole_camera_found_s") if events.get(k) is not None]
        t_known = min(reported) if reported else None
    response = t_react - t_known if t_react is not None and t_known is not None else None
    response_basis = "first report" if response is not None else None
    # An obstacle at rest that was known long before it mattered (the pole camera sees it from
    # the start) is answered when the rover's stopping envelope reaches it: the response time is
    # then from when braking became necessary by ground truth (true gap <= the controller's own
    # stopping need) to the brake command, the latency of localization, perception and control.
    gap_at_brake = None
    others = built.monitor.other_names
    if brake_onset is not None and brake_cause in others:
        g = gaps[others.index(brake_cause)]
        gap_at_brake = float(g[min(int(np.searchsorted(tg, brake_onset)), len(g) - 1)])
        if brake_cause == threat and status.threat_at_rest[braking[0]] > 0.5:
            mu, dyn, cfg = s.friction_mu, s.ego.dynamics, s.controller
            v_g = np.interp(tg, t, speed)
            need = stopping_distance(v_g, dyn, mu) + v_g / cfg.rate_hz + cfg.stop_margin_m
            hit = np.flatnonzero(g <= need)
            if len(hit):
                response, response_basis = brake_onset - float(tg[hit[0]]), "stopping envelope"
    agent_gaps = gaps[built.monitor.agent_slots]
    min_gap = float(np.min(agent_gaps)) if agent_gaps.size else None
    if collision:
        min_gap = 0.0
    sim_time = float(t_end)
    loc = {}
    if "ekf_pose" in series:
        from lbdrake.evaluation.localization import errors
        _, _, _, e = errors(series)
        inn = EkfInnovation(series["ekf_innovation"][1][:, -1])
        diag = MatcherDiagnostics(series["scan_match_diagnostics"][1][:, -1])
        loc = dict(localization_rmse_m=float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
                   heading_rmse_deg=float(np.sqrt(np.mean(e[:, 3] ** 2))),
                   scan_matches_accepted=int(inn.scan_accepted), scan_matches_rejected=int(diag.rejected_count),
                   scan_matches_gated=int(inn.scan_gated))
    extra = {}
    if s.occlusion_approaches and not collision:
        s_c, _ = built.ego.path.project(s.occlusion_approaches[0].lane[0])
        s_body = np.array([built.ego.path.project((px, py))[0] for px, py in zip(x[0], x[1])])
        past = np.flatnonzero(s_body - built.ego.rear_length >= s_c + JUNCTION_CLEAR_M)
        if len(past):
            extra["junction_clear_s"] = float(t[past[0]])
    if "v2i_stats" in series:
        last = V2iStats(series["v2i_stats"][1][:, -1])
        extra.update(v2i_sent=int(last.sent), v2i_delivered=int(last.delivered), v2i_lost=int(last.lost),
                     v2i_stale=int(last.stale_arrivals))
    return Outcome(
        scenario=name, policy=s.policy, perception_source=s.perception_source, seed=s.seed,
        collision=collision, collision_with=collision_with, collision_speed_mps=collision_speed,
        stopped=stopped, min_gap_m=min_gap, stop_gap_m=stop_gap, threat=threat,
        threat_first_observable_s=first_obs, slow_onset_s=slow_onset, brake_onset_s=brake_onset, brake_cause=brake_cause,
        response_time_s=response, braking_distance_m=braking_distance, ego_speed_at_brake_mps=v_brake,
        sim_time_s=sim_time, wall_time_s=wall, real_time_factor=sim_time / max(wall, 1e-9),
        end_reason=end["reason"], localization=s.localization, **loc, **extra, **events,
        response_basis=response_basis, gap_at_brake_m=gap_at_brake)


def _in_front_time(built: BuiltScenario, series: dict, agent) -> float | None:
    """First time the agent's footprint was on the rover's path, ahead of the rover's front."""
    t, x = series["ego_state"]
    ta, xa = series[f"{agent.name}_state"]
    path = built.ego.path
    # The agent crosses or stands in any orientation: its larger half extent, both ways.
    half = max(agent.half_length, agent.half_width)
    reach = built.ego.half_width + half
    for k in range(len(ta)):
        s_a, d_a = path.project((xa[0, k], xa[1, k]))
        j = min(int(np.searchsorted(t, ta[k])), len(t) - 1)
        s_front = path.project((x[0, j], x[1, j]))[0] + built.ego.half_length
        if abs(d_a) <= reach and s_a + half >= s_front:
            return float(ta[k])
    return None


def _name_threat(built: BuiltScenario, series: dict, status: np.ndarray, i: int) -> str | None:
    """What the controller's threat at status sample i was: the oracle's name for it, or, for a
    sensor-based obstacle, the ground-truth body nearest its position (within 1 m)."""
    names = built.perception.target_names
    tid = int(status.threat_id[i])
    if 0 <= tid < len(names):
        return names[tid]
    p = np.array([status.threat_x[i], status.threat_y[i]])
    if tid == ThreatMarker.GOAL:
        return "goal"
    if tid < 0 or not np.all(np.isfinite(p)):
        return None
    t = series["controller_status"][0][i]
    best, best_d = None, 1.0
    for name, c, yaw, half in built.static_footprints:
        cs, sn = math.cos(yaw), math.sin(yaw)
        dx, dy = p[0] - c[0], p[1] - c[1]
        lx, ly = abs(cs * dx + sn * dy) - half[0], abs(-sn * dx + cs * dy) - half[1]
        d = math.hypot(max(lx, 0.0), max(ly, 0.0))
        if d < best_d:
            best, best_d = name, d
    for v in built.agents:
        ta, xa = series[f"{v.name}_state"]
        k = min(int(np.searchsorted(ta, t)), len(ta) - 1)
        d = max(0.0, math.hypot(p[0] - xa[0, k], p[1] - xa[1, k]) - math.hypot(v.half_length, v.half_width))
        if d < best_d:
            best, best_d = v.name, d
    return best


def write_outputs(result: RunResult, out_dir: Path) -> dict:
    """Writes summary.json and timeseries.npz (and replay.html when recorded); returns paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {}
    summary = out_dir / "summary.json"
    summary.write_text(json.dumps(result.outcome.to_json(), indent=2) + "\n")
    paths["summary"] = summary
    arrays = {}
    for k, (t, d) in result.series.items():
        arrays[f"{k}__t"] = t
        arrays[f"{k}__data"] = d
    series = out_dir / "timeseries.npz"
    np.savez_compressed(series, **arrays)
    paths["timeseries"] = series
    if result.built.meshcat is not None:
        html = out_dir / "replay.html"
        html.write_text(result.built.meshcat.StaticHtml())
        paths["replay"] = html
    return paths


def format_outcome(o: Outcome) -> str:
    def f(v, unit="", fmt="{:.2f}"):
        return "n/a" if v is None else fmt.format(v) + unit
    verdict = (f"COLLISION with {o.collision_with} at {f(o.collision_speed_mps, ' m/s')}" if o.collision
               else "STOPPED without collision" if o.stopped else "no collision, did not stop")
    lines = [
        f"scenario {o.scenario}  policy {o.policy}  perception {o.perception_source}"
        f"{' (reference)' if o.perception_source == 'oracle' else ''}  seed {o.seed}",
        f"  outcome           {verdict}",
        f"  threat            {o.threat or 'n/a'} (first observable at {f(o.threat_first_observable_s, ' s')})",
        f"  slow onset        {f(o.slow_onset_s, ' s')}",
        f"  brake onset       {f(o.brake_onset_s, ' s')} for {o.brake_cause or 'n/a'} at {f(o.ego_speed_at_brake_mps, ' m/s')}",
        f"  response time     {f(o.response_time_s, ' s')}{f' (from {o.response_basis})' if o.response_basis else ''}",
        f"  braking distance  {f(o.braking_distance_m, ' m')} from a gap of {f(o.gap_at_brake_m, ' m')}",
        f"  min gap to agent  {f(o.min_gap_m, ' m')}   stop gap {f(o.stop_gap_m, ' m')}",
        *([f"  localization      {o.localization}: EKF vs truth {f(o.localization_rmse_m, ' m', '{:.3f}')} "
           f"horizontal RMSE, heading {f(o.heading_rmse_deg, ' deg', '{:.3f}')}; scan matches "
           f"{o.scan_matches_accepted} used, {o.scan_matches_rejected} rejected by the matcher, "
           f"{o.scan_matches_gated} gated by the EKF"] if o.localization_rmse_m is not None else []),
        *([f"  found by sensors  onboard {f(o.onboard_found_s, ' s')} (rover at {f(o.ego_speed_at_found_mps, ' m/s')}), "
           f"pole camera {f(o.pole_camera_found_s, ' s')} (at the rover {f(o.camera_found_s, ' s')}); in front of the rover {f(o.in_front_s, ' s')}"]
          if o.perception_source == "sensors" else []),
        *([f"  junction cleared  {f(o.junction_clear_s, ' s')}"] if o.junction_clear_s is not None else []),
        *([f"  V2I messages      {o.v2i_sent} sent, {o.v2i_delivered} delivered, {o.v2i_lost} lost, "
           f"{o.v2i_stale} arrived out of date"] if o.v2i_sent is not None else []),
        f"  simulated         {o.sim_time_s:.2f} s in {o.wall_time_s:.2f} s wall "
        f"({o.real_time_factor:.1f}x real time), ended by {o.end_reason}",
    ]
    return "\n".join(lines)
