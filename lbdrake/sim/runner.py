"""Runs a built scenario: simulate, end the run by its rules, write its files. The outcome
metrics are computed in ``sim/outcome.py``."""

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
from lbdrake.scenario import Scenario, dump_scenario
from lbdrake.sim.collision_monitor import Contact
from lbdrake.sim.outcome import (  # noqa: F401  (JUNCTION_CLEAR_M, STANDSTILL_SPEED: re-exported)
    JUNCTION_CLEAR_M,
    STANDSTILL_SPEED,
    TIMING_FIELDS,
    Outcome,
    compute_outcome,
)
from lbdrake.versions import versions
from lbdrake.viz.run_plots import write_run_plots


@dc.dataclass
class RunResult:
    outcome: Outcome
    series: dict  # name -> (times, data rows)
    built: BuiltScenario


class EndRules:
    """Ends a run early (Simulator monitor): on contact; when the rover's rear is through the
    junction (``end_when_junction_cleared``); after a lasting stop for an obstacle that stays (the
    far wall, a parked car — a stop for a moving agent waits for it to pass); after a lasting hold
    by caution alone (nothing can vouch for the hidden lane: it would wait for ever).

    It runs after every step of every event source (plant, lidar slices, cameras...). Contact can
    change only when the plant steps; the other rules are checked at the controller's rate (they
    are about seconds-long holds and a 5 cm margin)."""

    def __init__(self, built: BuiltScenario, root_context):
        s = built.scenario
        self._built = built
        self.reason, self.contact = "duration", None
        self._since = {}  # rule -> when its condition began to hold
        self._contact = (built.monitor.GetOutputPort("contact"), built.monitor.GetMyContextFromRoot(root_context))
        self._state = (
            built.plant.get_state_output_port(built.ego.instance),
            built.plant.GetMyContextFromRoot(root_context),
        )
        self._status = (built.controller.GetOutputPort("status"), built.controller.GetMyContextFromRoot(root_context))
        self._holds = (
            ("stopped", s.simulation.end_after_standstill_s),
            ("held by caution", s.simulation.end_after_caution_standstill_s),
        )
        self._s_junction = None
        if s.simulation.end_when_junction_cleared and s.occlusion_approaches:
            # Cleared once the rover's rear is past every approach's conflict point.
            self._s_junction = (
                max(built.ego.path.project(a.lane[0])[0] for a in s.occlusion_approaches) + JUNCTION_CLEAR_M
            )
        self._plant_dt, self._rules_dt = s.simulation.plant_time_step_s, 1.0 / s.controller.rate_hz
        self._checked_step, self._next_rules = -1, 0.0

    def __call__(self, root_context):
        t = root_context.get_time()
        step = int(t / self._plant_dt + 1e-6)  # the plant step whose state this is
        if step == self._checked_step:
            return EventStatus.Succeeded()
        self._checked_step = step
        c = Contact(self._contact[0].Eval(self._contact[1]))
        if c.in_contact > 0.5:
            self.contact = (t, int(c.other), float(c.relative_speed_mps))
            return self._end("collision")
        if t < self._next_rules:
            return EventStatus.Succeeded()
        self._next_rules = t + 0.999 * self._rules_dt
        x = self._state[0].Eval(self._state[1])
        ego = self._built.ego
        if self._s_junction is not None and ego.path.project(x[:2])[0] - ego.rear_length >= self._s_junction + 0.05:
            return self._end("junction cleared")
        status = ControllerStatus(self._status[0].Eval(self._status[1]))
        still = math.hypot(x[3], x[4]) < STANDSTILL_SPEED
        holding = {
            "stopped": still and status.mode >= Mode.STOP and status.threat_stays > 0.5,
            "held by caution": still and int(status.threat_id) == ThreatMarker.CAUTION,
        }
        for reason, duration in self._holds:
            if not (holding[reason] and duration > 0):
                self._since.pop(reason, None)
            elif t - self._since.setdefault(reason, t) >= duration:
                return self._end(reason)
        return EventStatus.Succeeded()

    def _end(self, reason: str):
        self.reason = reason
        return EventStatus.ReachedTermination(self._built.diagram, reason)


class ProgressBar:
    """tqdm over simulated time with the real-time factor, updated from the simulator's monitor
    at most every ``every_s`` of wall time (the monitor runs after every step)."""

    def __init__(self, duration_s: float, every_s: float = 0.2, file=None):
        from tqdm import tqdm

        self._bar = tqdm(
            total=round(duration_s, 3),
            leave=False,
            dynamic_ncols=True,
            file=file,
            desc="simulating",
            bar_format="{desc} {n:.2f}/{total:.2f} s simulated |{bar}| {elapsed} wall{postfix}",
        )
        self._every, self._wall0, self._next = every_s, time.perf_counter(), 0.0

    def watching(self, monitor):
        def watched(root_context):
            wall = time.perf_counter() - self._wall0
            if wall >= self._next:
                self._next = wall + self._every
                t = root_context.get_time()
                self._bar.n = round(min(t, self._bar.total), 3)
                self._bar.set_postfix_str(f"{t / max(wall, 1e-9):.2f}x real time", refresh=True)
            return monitor(root_context)

        return watched

    def close(self) -> None:
        self._bar.close()


def simulate(
    scenario: Scenario,
    name: str = "scenario",
    meshcat=None,
    record: bool = False,
    realtime_rate: float = 0.0,
    bag=None,
    progress: bool = False,
) -> RunResult:
    """``bag``: a BagConfig (lbdrake/io/bag_recorder.py) to record a ROS 2 bag of the run.
    ``progress``: a progress bar on stderr (simulated time, real-time factor)."""
    built = build(scenario, meshcat=meshcat, bag=bag)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    built.set_initial_conditions(context)
    rules = EndRules(built, context)
    bar = ProgressBar(scenario.simulation.duration_s) if progress else None
    simulator.set_monitor(rules if bar is None else bar.watching(rules))
    simulator.set_target_realtime_rate(realtime_rate)
    if record and built.visualizer is not None:
        built.visualizer.StartRecording(False)
    try:
        simulator.Initialize()
        wall0 = time.perf_counter()
        simulator.AdvanceTo(scenario.simulation.duration_s)
        wall = time.perf_counter() - wall0
    finally:
        if built.bag is not None:
            built.bag.close()  # however the run ends (early, or failing): a readable bag
        if bar is not None:
            bar.close()
    if record and built.visualizer is not None:
        built.visualizer.StopRecording()
        built.visualizer.PublishRecording()
    series = {
        k: (log.FindLog(context).sample_times().copy(), log.FindLog(context).data().copy())
        for k, log in built.loggers.items()
    }
    first_observed = (
        built.perception.GetOutputPort("first_observed_s").Eval(built.perception.GetMyContextFromRoot(context)).copy()
    )
    found = (
        built.detections.first_found(built.detections.GetMyContextFromRoot(context))
        if built.detections is not None
        else {}
    )
    end = {"reason": rules.reason, "contact": rules.contact}
    outcome = compute_outcome(built, series, end, context.get_time(), wall, name, first_observed, found)
    return RunResult(outcome, series, built)


def write_outputs(result: RunResult, out_dir: Path) -> dict:
    """Writes summary.json (the outcome; its wall-clock timing in timing.json), timeseries.npz, the resolved scenario (``scenario.yaml``: load it with
    ``lbdrake run scenario.yaml --scenario NAME`` to run the same again) with ``versions.json``,
    plots.png (lbdrake/viz/run_plots.py) and replay.html when recorded; returns the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {
        "summary": out_dir / "summary.json",
        "timing": out_dir / "timing.json",
        "timeseries": out_dir / "timeseries.npz",
        "scenario": out_dir / "scenario.yaml",
        "versions": out_dir / "versions.json",
    }
    summary = result.outcome.to_json()
    # Wall-clock time differs from run to run: apart, so that the same scenario and seed give the
    # same summary.json byte for byte.
    timing = {k: summary.pop(k) for k in TIMING_FIELDS}
    paths["summary"].write_text(json.dumps(summary, indent=2) + "\n")
    paths["timing"].write_text(json.dumps(timing, indent=2) + "\n")
    arrays = {}
    for k, (t, d) in result.series.items():
        arrays[f"{k}__t"] = t
        arrays[f"{k}__data"] = d
    np.savez_compressed(paths["timeseries"], **arrays)
    paths["scenario"].write_text(dump_scenario(result.built.scenario, result.outcome.scenario))
    paths["versions"].write_text(json.dumps(versions(), indent=2) + "\n")
    paths["plots"] = out_dir / "plots.png"
    write_run_plots(result.built, result.outcome, result.series, paths["plots"])
    if result.built.meshcat is not None:
        paths["replay"] = out_dir / "replay.html"
        paths["replay"].write_text(result.built.meshcat.StaticHtml())
    return paths


def format_outcome(o: Outcome) -> str:
    def f(v, unit="", fmt="{:.2f}"):
        return "n/a" if v is None else fmt.format(v) + unit

    verdict = (
        f"COLLISION with {o.collision_with} at {f(o.collision_speed_mps, ' m/s')}"
        if o.collision
        else "STOPPED without collision"
        if o.stopped
        else "no collision, did not stop"
    )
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
        *(
            [
                f"  localization      {o.localization}: EKF vs truth {f(o.localization_rmse_m, ' m', '{:.3f}')} "
                f"horizontal RMSE, heading {f(o.heading_rmse_deg, ' deg', '{:.3f}')}; scan matches "
                f"{o.scan_matches_accepted} used, {o.scan_matches_rejected} rejected by the matcher, "
                f"{o.scan_matches_gated} gated by the EKF, {o.ekf_pose_resets} pose resets after rejections in a row"
            ]
            if o.localization_rmse_m is not None
            else []
        ),
        *(
            [
                f"  found by sensors  onboard {f(o.onboard_found_s, ' s')} (rover at {f(o.ego_speed_at_found_mps, ' m/s')}), "
                f"pole camera {f(o.pole_camera_found_s, ' s')} (at the rover {f(o.camera_found_s, ' s')}); in front of the rover {f(o.in_front_s, ' s')}"
            ]
            if o.perception_source == "sensors"
            else []
        ),
        *([f"  junction cleared  {f(o.junction_clear_s, ' s')}"] if o.junction_clear_s is not None else []),
        *(
            [
                f"  V2I messages      {o.v2i_sent} sent, {o.v2i_delivered} delivered, {o.v2i_lost} lost, "
                f"{o.v2i_stale} arrived out of date"
            ]
            if o.v2i_sent is not None
            else []
        ),
        *[
            f"  fault             {x['target']} {x['kind']} {x['start_s']:.2f}-"
            f"{'end' if x['end_s'] is None else format(x['end_s'], '.2f')} s: "
            + (
                "not detected"
                if x["detected_s"] is None
                else f"detected at {x['detected_s']:.2f} s by {x['detection'].split(':')[0]}"
            )
            + ("" if x.get("reacted_s") is None else f", reacted at {x['reacted_s']:.2f} s")
            for x in (o.faults or [])
        ],
        f"  simulated         {o.sim_time_s:.2f} s in {o.wall_time_s:.2f} s wall "
        f"({o.real_time_factor:.1f}x real time), ended by {o.end_reason}",
    ]
    return "\n".join(lines)
