"""The outcome of a run, computed from its logged series: one small function per group of
fields (collision, threat, braking, response, seed 003's detection events, localization,
junction, V2I, per agent). Definitions (README, "Using it"): response time = reaction - first
moment the threat was known; braking distance = travel from brake onset to standstill; stop gap = distance to
the brake cause at standstill; collision = any contact of the rover's body (SceneGraph)."""

from __future__ import annotations

import dataclasses as dc
import math

import numpy as np

from lbdrake.comms.v2i_link import V2iStats
from lbdrake.control.collision_aware_controller import ControllerStatus, Mode, ThreatMarker, v2i_distrusted
from lbdrake.control.policy import Policy
from lbdrake.estimation.accuracy import errors
from lbdrake.estimation.ekf import EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics
from lbdrake.faults.injection import GNSS_VALID, LOGGED_STAMP_ROW
from lbdrake.perception.occlusion_monitor import SILENT_AFTER_PERIODS
from lbdrake.perception.stages import COVERAGE_SENSORS

STANDSTILL_SPEED = 0.02
# The junction is cleared when the rover's rear is this far past the hidden lane's conflict point.
JUNCTION_CLEAR_M = 0.5
# A sensor-based obstacle is named after the ground-truth body within this distance of it.
NAMING_RADIUS_M = 1.0
# Outcome fields measured on the wall clock (they differ from run to run of the same scenario).
TIMING_FIELDS = ("wall_time_s", "real_time_factor")
# Outcome fields that are lists of records (summary.json has them; a results table has not).
RECORD_FIELDS = ("agents", "approaches", "faults")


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
    localization_rmse_m: float | None = None  # horizontal, EKF vs truth
    heading_rmse_deg: float | None = None
    scan_matches_accepted: int | None = None
    scan_matches_rejected: int | None = None  # by the matcher's own gates
    scan_matches_gated: int | None = None  # by the EKF's Mahalanobis gate
    ekf_pose_resets: int | None = None  # re-initialised from the match after rejections in a row
    # When the rover's rear had passed every hidden approach's lane (0.5 m beyond its conflict
    # point; the last of them): the time to clear the junction.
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
    pole_camera_found_s: float | None = None  # first tracked by the pole camera, before the link
    in_front_s: float | None = None
    ego_speed_at_found_mps: float | None = None
    ego_speed_at_in_front_mps: float | None = None
    ego_speed_at_reaction_mps: float | None = None
    # "first report" (reaction - first report by any channel) or "stopping envelope" (brake
    # command - when braking became necessary by ground truth, for an obstacle at rest).
    response_basis: str | None = None
    gap_at_brake_m: float | None = None  # true gap to the brake cause at brake onset
    # Per agent (every agent, not only the threat): name, first observable (oracle), first found
    # per channel, minimum gap, in front of the rover, whether the rover braked for it, collision.
    agents: list | None = None
    # Per hidden approach: name and when the rover's rear was JUNCTION_CLEAR_M past its conflict point.
    approaches: list | None = None
    # Per configured fault (lbdrake/faults/timeline.py): target, kind, window, when the data
    # showed it and how (``detection``; for the link and the pole camera: their data older than
    # the controller's v2i_lost_s, resp. v2i_fresh_s for connected_cautious) and, for those two,
    # when the controller reacted (its first caution limit or higher mode from then on), or None.
    faults: list | None = None

    def to_json(self) -> dict:
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            return v

        return {k: clean(v) for k, v in dc.asdict(self).items()}


@dc.dataclass
class RunLog:
    """The logged series of a run, read once: the rover's state and speed, the controller's
    status and command, the gaps to everything."""

    t: np.ndarray
    x: np.ndarray
    speed: np.ndarray
    ts: np.ndarray
    status: ControllerStatus
    cmd: np.ndarray
    tg: np.ndarray
    gaps: np.ndarray
    series: dict

    @staticmethod
    def of(series: dict) -> RunLog:
        t, x = series["ego_state"]
        ts, status = series["controller_status"]
        tg, gaps = series["gaps"]
        return RunLog(
            t, x, np.hypot(x[3], x[4]), ts, ControllerStatus(status), series["controller_command"][1], tg, gaps, series
        )

    def first_at_rest(self, t_from: float, t_to: float = math.inf) -> int | None:
        """Index of the first logged sample in [t_from, t_to] with the rover at rest, or None."""
        at_rest = np.flatnonzero((self.t >= t_from) & (self.speed < STANDSTILL_SPEED) & (self.t <= t_to))
        return int(at_rest[0]) if len(at_rest) else None

    def speed_at(self, tq: float | None) -> float | None:
        return None if tq is None else float(self.speed[min(int(np.searchsorted(self.t, tq)), len(self.speed) - 1)])

    def gap_at(self, row: int, tq: float) -> float:
        g = self.gaps[row]
        return float(g[min(int(np.searchsorted(self.tg, tq)), len(g) - 1)])


def compute_outcome(
    built,
    series: dict,
    end: dict,
    t_end: float,
    wall: float,
    name: str,
    first_observed: np.ndarray,
    found: dict | None = None,
) -> Outcome:
    s, log = built.scenario, RunLog.of(series)
    fields = dict(
        scenario=name,
        policy=s.policy,
        perception_source=s.perception_source,
        seed=s.seed,
        localization=s.localization,
        end_reason=end["reason"],
        sim_time_s=float(t_end),
        wall_time_s=wall,
        real_time_factor=float(t_end) / max(wall, 1e-9),
    )
    fields.update(collision_fields(built, end))
    fields.update(threat_fields(built, first_observed))
    t_stop_limit = end["contact"][0] if fields["collision"] else t_end
    fields.update(braking_fields(built, log, fields["collision"], t_stop_limit))
    t_react = reaction_time(built, log, fields["threat"])
    events = detection_event_fields(built, log, fields["threat"], found or {})
    events["ego_speed_at_reaction_mps"] = log.speed_at(t_react)
    fields.update(events)
    fields.update(response_fields(built, log, fields, t_react))
    fields.update(min_gap_fields(built, log, fields["collision"]))
    fields.update(localization_fields(series))
    fields.update(junction_fields(built, log, fields["collision"]))
    fields.update(v2i_fields(series))
    fields["faults"] = fault_records(built, log)
    fields["agents"] = per_agent_records(built, log, first_observed, found or {}, fields)
    return Outcome(**fields)


def collision_fields(built, end: dict) -> dict:
    if end["reason"] != "collision":
        return dict(collision=False, collision_with=None, collision_speed_mps=None)
    _, other, relative_speed = end["contact"]
    return dict(collision=True, collision_with=built.monitor.other_names[other], collision_speed_mps=relative_speed)


def threat_fields(built, first_observed: np.ndarray) -> dict:
    """The threat: the first agent the rover could observe (else the first agent)."""
    names = built.perception.dynamic_target_names
    threat = first_obs = None
    for k, n in enumerate(names):
        if math.isfinite(first_observed[k]) and (first_obs is None or first_observed[k] < first_obs):
            threat, first_obs = n, float(first_observed[k])
    if threat is None and names:
        threat = names[0]
    return dict(threat=threat, threat_first_observable_s=first_obs)


def braking_fields(built, log: RunLog, collision: bool, t_stop_limit: float) -> dict:
    """Brake onset: the first control period that commanded a stop (slowing down is reported
    separately as slow onset); the braking distance and stop gap when the rover came to rest."""
    st = log.status
    slowing = np.flatnonzero(st.mode == Mode.SLOW)
    out = dict(
        slow_onset_s=float(log.ts[slowing[0]]) if len(slowing) else None,
        brake_onset_s=None,
        brake_cause=None,
        braking_distance_m=None,
        ego_speed_at_brake_mps=None,
        stopped=False,
        stop_gap_m=None,
    )
    braking = np.flatnonzero((st.mode >= Mode.STOP) & (log.cmd[0] <= -built.scenario.controller.brake_onset_decel_mps2))
    if not len(braking):
        return out
    i = braking[0]
    out.update(brake_onset_s=float(log.ts[i]), brake_cause=name_threat(built, log, i))
    k0 = int(np.searchsorted(log.t, out["brake_onset_s"]))
    out["ego_speed_at_brake_mps"] = float(log.speed[min(k0, len(log.speed) - 1)])
    k1 = log.first_at_rest(out["brake_onset_s"], t_stop_limit)
    if k1 is not None and not collision:
        out["stopped"] = True
        out["braking_distance_m"] = float(
            np.sum(np.hypot(np.diff(log.x[0, k0 : k1 + 1]), np.diff(log.x[1, k0 : k1 + 1])))
        )
        others = built.monitor.other_names
        if out["brake_cause"] in others:
            out["stop_gap_m"] = log.gap_at(others.index(out["brake_cause"]), log.t[k1])
    return out


def reaction_time(built, log: RunLog, threat: str | None) -> float | None:
    """The first reaction (slowing down or braking) to the threat."""
    if threat is None:
        return None
    for i in np.flatnonzero(log.status.mode >= Mode.SLOW):
        if name_threat(built, log, i) == threat:
            return float(log.ts[i])
    return None


def detection_event_fields(built, log: RunLog, threat: str | None, found: dict) -> dict:
    """Seed 003 table 2's events for the threat (an agent): first report per channel, in front."""
    agent_names = [v.name for v in built.agents]
    if threat not in agent_names:
        return {}
    a = agent_names.index(threat)
    events = {}
    for key, channel in (
        ("onboard_found_s", "onboard"),
        ("camera_found_s", "v2i"),
        ("pole_camera_found_s", "pole_camera"),
    ):
        tf = found.get(channel, [math.inf] * len(agent_names))[a]
        events[key] = tf if math.isfinite(tf) else None
    events["in_front_s"] = in_front_time(built, log, built.agents[a])
    events["ego_speed_at_found_mps"] = log.speed_at(events["onboard_found_s"])
    events["ego_speed_at_in_front_mps"] = log.speed_at(events["in_front_s"])
    return events


def response_fields(built, log: RunLog, fields: dict, t_react: float | None) -> dict:
    """Response time from the first moment the threat was observable (oracle), or, with sensor
    perception, first reported by any channel (seed 003: "reaction after found"), to the first
    reaction. An obstacle at rest that was known long before it mattered (the pole camera sees it
    from the start) is answered when the rover's stopping envelope reaches it: the response time
    is then from when braking became necessary by ground truth (true gap <= the controller's own
    stopping need) to the brake command — the latency of localization, perception and control."""
    s = built.scenario
    t_known = fields["threat_first_observable_s"]
    if s.perception_source == "sensors":
        reported = [fields.get(k) for k in ("onboard_found_s", "pole_camera_found_s") if fields.get(k) is not None]
        t_known = min(reported) if reported else None
    response = t_react - t_known if t_react is not None and t_known is not None else None
    out = dict(
        response_time_s=response, response_basis="first report" if response is not None else None, gap_at_brake_m=None
    )
    others, cause, onset = built.monitor.other_names, fields["brake_cause"], fields["brake_onset_s"]
    if onset is None or cause not in others:
        return out
    row = others.index(cause)
    out["gap_at_brake_m"] = log.gap_at(row, onset)
    first_brake = int(np.flatnonzero(log.ts >= onset)[0])
    if cause == fields["threat"] and log.status.threat_at_rest[first_brake] > 0.5:
        need = built.controller.stopping_need(np.interp(log.tg, log.t, log.speed))
        hit = np.flatnonzero(log.gaps[row] <= need)
        if len(hit):
            out.update(response_time_s=onset - float(log.tg[hit[0]]), response_basis="stopping envelope")
    return out


def min_gap_fields(built, log: RunLog, collision: bool) -> dict:
    agent_gaps = log.gaps[built.monitor.agent_slots]
    min_gap = float(np.min(agent_gaps)) if agent_gaps.size else None
    return dict(min_gap_m=0.0 if collision else min_gap)


def localization_fields(series: dict) -> dict:
    if "ekf_pose" not in series:
        return {}
    _, _, _, e = errors(series)
    inn = EkfInnovation(series["ekf_innovation"][1][:, -1])
    diag = MatcherDiagnostics(series["scan_match_diagnostics"][1][:, -1])
    return dict(
        localization_rmse_m=float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))),
        heading_rmse_deg=float(np.sqrt(np.mean(e[:, 3] ** 2))),
        scan_matches_accepted=int(inn.scan_accepted),
        scan_matches_rejected=int(diag.rejected_count),
        scan_matches_gated=int(inn.scan_gated),
        ekf_pose_resets=int(inn.scan_resets),
    )


def junction_fields(built, log: RunLog, collision: bool) -> dict:
    """When the rover's rear had passed each hidden approach's conflict point by JUNCTION_CLEAR_M;
    the junction is cleared once every approach is (the last of them)."""
    approaches = built.scenario.occlusion_approaches
    if not approaches:
        return {}
    path = built.ego.path
    s_rear = np.array([path.project((px, py))[0] for px, py in zip(log.x[0], log.x[1])]) - built.ego.rear_length
    records = []
    for a in approaches:
        past = np.flatnonzero(s_rear >= path.project(a.lane[0])[0] + JUNCTION_CLEAR_M)
        records.append(dict(name=a.name, clear_s=float(log.t[past[0]]) if len(past) and not collision else None))
    times = [r["clear_s"] for r in records]
    out = dict(approaches=records)
    if all(t is not None for t in times):
        out["junction_clear_s"] = max(times)
    return out


def per_agent_records(built, log: RunLog, first_observed: np.ndarray, found: dict, fields: dict) -> list:
    names = list(built.perception.dynamic_target_names)
    slots = dict(zip(built.monitor.other_names, range(len(built.monitor.other_names))))
    records = []
    for a, agent in enumerate(built.agents):
        k = names.index(agent.name) if agent.name in names else None
        channel = {c: found.get(c, [math.inf] * len(built.agents))[a] for c in ("onboard", "v2i", "pole_camera")}
        gap = log.gaps[slots[agent.name]] if agent.name in slots else np.zeros(0)
        records.append(
            dict(
                name=agent.name,
                first_observable_s=float(first_observed[k])
                if k is not None and math.isfinite(first_observed[k])
                else None,
                onboard_found_s=_finite(channel["onboard"]),
                camera_found_s=_finite(channel["v2i"]),
                pole_camera_found_s=_finite(channel["pole_camera"]),
                min_gap_m=0.0 if fields["collision_with"] == agent.name else (float(gap.min()) if gap.size else None),
                in_front_s=in_front_time(built, log, agent) if f"{agent.name}_state" in log.series else None,
                braked_for=fields["brake_cause"] == agent.name,
                collision=fields["collision_with"] == agent.name,
            )
        )
    return records


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def v2i_fields(series: dict) -> dict:
    if "v2i_stats" not in series:
        return {}
    last = V2iStats(series["v2i_stats"][1][:, -1])
    return dict(
        v2i_sent=int(last.sent),
        v2i_delivered=int(last.delivered),
        v2i_lost=int(last.lost),
        v2i_stale=int(last.stale_arrivals),
    )


def fault_records(built, log: RunLog) -> list:
    """What each configured fault did: when the data showed it (``detection`` says how), and, for
    the link and the pole camera, which the controller watches, and the sensors the cautious
    policies' occlusion monitor watches, when the controller reacted (slowed or took caution)."""
    out = []
    for f in built.scenario.faults:
        detected, how = fault_detection(built, log, f)
        reacted = None
        watched = f.target in WATCHED_TARGETS or _occlusion_silent_since(log, f) is not None
        if detected is not None and watched:
            after = np.flatnonzero(
                (log.ts >= detected) & ((log.status.mode >= Mode.SLOW) | (log.status.threat_id == ThreatMarker.CAUTION))
            )
            reacted = float(log.ts[after[0]]) if len(after) else None
        out.append(
            dict(
                target=f.target,
                kind=f.kind,
                start_s=f.start_s,
                end_s=_finite(min(f.end_s, log.t[-1])),
                detected_s=detected,
                detection=how,
                reacted_s=reacted,
            )
        )
    return out


# The targets the controller watches (the V2I data's age); the others only show in the data.
WATCHED_TARGETS = ("v2i", "pole_camera")
# A producer is silent once no new capture stamp has reached its readers for this many periods
# (the logs sample at log_rate_hz, so a normal gap looks up to one log period longer).
SILENCE_PERIODS = 1.5


def fault_detection(built, log: RunLog, f) -> tuple[float | None, str]:
    """(when the fault first showed, how): for the link and the pole camera the controller's link
    watch; for a silent producer its readers' input stamp standing still; for a GNSS blackout the
    first fix without a position; for an IMU bias or noise the EKF's scan-match gate."""
    s = built.scenario
    if f.target in WATCHED_TARGETS:
        limit = "v2i_fresh_s" if s.policy == "connected_cautious" else "v2i_lost_s"
        return (
            link_silent_since(built, log, f.start_s),
            f"the controller's link watch: V2I data older than controller.{limit}",
        )
    series = log.series.get(f"fault_{f.target}")
    if series is None:
        return None, "not logged"
    if f.target == "gnss":
        tv, fix = series
        stamp, valid = fix[LOGGED_STAMP_ROW["gnss"]], fix[GNSS_VALID]
        hit = np.flatnonzero((tv >= f.start_s) & (tv < f.end_s) & (stamp >= f.start_s) & (valid < 0.5))
        return (
            float(tv[hit[0]]) if len(hit) else None,
            "the first fix without a position in the window (the EKF skips it)",
        )
    if f.target == "imu" and f.kind != "blackout":
        return (
            ekf_gated_since(log, f.start_s, f.end_s),
            "the EKF's scan-match gate: the first scan update rejected (NIS above its 0.999 "
            "quantile) in the window; a bias the filter absorbs into its bias states shows nowhere",
        )
    ekf = _ekf_silent_since(built, log, f)
    if ekf is not None:
        return ekf
    silent = _occlusion_silent_since(log, f)
    if silent is not None:
        return silent, (
            f"the occlusion monitor: no new {f.target} data for {SILENT_AFTER_PERIODS:g} periods, "
            f"the {f.target} vouches for nothing (caution slows to what the other sensors vouch for)"
        )
    period = 1.0 / _producer_rate_hz(built, f.target)
    tv, data = series
    gap = SILENCE_PERIODS * period
    detected = silent_since(tv, data[LOGGED_STAMP_ROW[f.target]], f.start_s, f.end_s + gap, gap)
    unchecked = {"stereo": "; the lidar-stereo fusion fuses none older than fusion max_age_periods"}.get(f.target, "")
    return detected, (
        f"the {f.target} data its readers get stopped advancing: no new capture stamp for "
        f"{SILENCE_PERIODS:g} periods ({gap:.3f} s; from the logs, no block flags it){unchecked}"
    )


def _ekf_silent_since(built, log: RunLog, f) -> tuple[float | None, str] | None:
    """For an IMU blackout or a scan-matcher blackout, the EKF's own flag: the newest IMU sample
    older than IMU_SILENT_PERIODS sample periods (it then inflates its process noise), the
    newest scan-pose measurement older than SILENCE_PERIODS scan periods (it coasts on the IMU,
    its covariance grows). None: not an EKF-watched fault, or no EKF."""
    from lbdrake.estimation.ekf import IMU_SILENT_PERIODS

    series = log.series.get("ekf_innovation")
    if series is None or (f.target, f.kind) not in (("imu", "blackout"), ("scan_matcher", "blackout")):
        return None
    tv, data = series
    inn = EkfInnovation(data)
    if f.target == "imu":
        limit, age = IMU_SILENT_PERIODS / built.scenario.ego.imu.rate_hz, inn.imu_age_s
        how = (
            f"the EKF: its newest IMU sample older than {IMU_SILENT_PERIODS:g} sample periods "
            f"({limit:.3f} s); it coasts on the held sample, its process noise a vehicle's (ekf.silent_imu_*)"
        )
    else:
        limit, age = SILENCE_PERIODS / _producer_rate_hz(built, f.target), inn.scan_age_s
        how = (
            f"the EKF: no new scan-pose measurement for {SILENCE_PERIODS:g} scan periods ({limit:.3f} s); "
            f"it coasts on the IMU, its covariance growing"
        )
    hit = np.flatnonzero((tv >= f.start_s) & (tv < f.end_s + 1.0) & (np.asarray(age) > limit))
    return (float(tv[hit[0]]) if len(hit) else None), how


def _occlusion_silent_since(log: RunLog, f) -> float | None:
    """When the occlusion monitor (the cautious policies') first counted the fault's sensor
    silent in the fault's window plus its silence limit, if it watches that sensor."""
    series = log.series.get("occlusion_silent")
    if series is None or f.target not in COVERAGE_SENSORS:
        return None
    tv, flags = series
    row = COVERAGE_SENSORS.index(f.target)
    if row >= flags.shape[0]:
        return None
    hit = np.flatnonzero((tv >= f.start_s) & (tv < f.end_s + 1.0) & (flags[row] > 0.5))
    return float(tv[hit[0]]) if len(hit) else None


def _producer_rate_hz(built, target: str) -> float:
    s = built.scenario
    if target in ("lidar", "scan_matcher"):
        return built.lidars[0].spec.rotation_rate_hz
    return s.ego.stereo.rate_hz if target == "stereo" else s.ego.imu.rate_hz


def silent_since(tv: np.ndarray, stamps: np.ndarray, t0: float, t1: float, gap: float) -> float | None:
    """First log time in [t0, t1] at which the stamp had not changed for longer than ``gap``."""
    changed = np.r_[True, stamps[1:] != stamps[:-1]]
    last_change = np.maximum.accumulate(np.where(changed, tv, -np.inf))
    hit = np.flatnonzero((tv >= t0) & (tv <= t1) & (tv - last_change > gap))
    return float(tv[hit[0]]) if len(hit) else None


def ekf_gated_since(log: RunLog, t0: float, t1: float) -> float | None:
    """First log time in [t0, t1) at which the EKF had rejected a scan update since t0."""
    if "ekf_innovation" not in log.series:
        return None
    tv, inn = log.series["ekf_innovation"]
    gated = EkfInnovation(inn).scan_gated
    before = gated[tv < t0][-1] if np.any(tv < t0) else 0.0
    hit = np.flatnonzero((tv >= t0) & (tv < t1) & (gated > before))
    return float(tv[hit[0]]) if len(hit) else None


def link_silent_since(built, log: RunLog, t0: float) -> float | None:
    """First time from t0 the controller counts the V2I data as lost (connected: older than
    v2i_lost_s, and the run older than that) or stale (connected_cautious: older than v2i_fresh_s)."""
    if "v2i_stats" not in log.series:
        return None
    tv, stats = log.series["v2i_stats"]
    age = V2iStats(stats).data_age_s
    caution = Policy.of(built.scenario.policy).caution.value
    hit = np.flatnonzero((tv >= t0) & v2i_distrusted(caution, age, tv, built.scenario.controller))
    return float(tv[hit[0]]) if len(hit) else None


def in_front_time(built, log: RunLog, agent) -> float | None:
    """First time the agent's footprint was on the rover's path, ahead of the rover's front."""
    ta, xa = log.series[f"{agent.name}_state"]
    path = built.ego.path
    # The agent crosses or stands in any orientation: its larger half extent, both ways.
    half = max(agent.half_length, agent.half_width)
    reach = built.ego.half_width + half
    for k in range(len(ta)):
        s_a, d_a = path.project((xa[0, k], xa[1, k]))
        j = min(int(np.searchsorted(log.t, ta[k])), len(log.t) - 1)
        s_front = path.project((log.x[0, j], log.x[1, j]))[0] + built.ego.half_length
        if abs(d_a) <= reach and s_a + half >= s_front:
            return float(ta[k])
    return None


def name_threat(built, log: RunLog, i: int) -> str | None:
    """What the controller's threat at status sample i was: the oracle's name for it, or, for a
    sensor-based obstacle, the ground-truth body nearest its position (within NAMING_RADIUS_M)
    then or at the obstacle's capture time."""
    names = built.perception.target_names
    st = log.status
    tid = int(st.threat_id[i])
    if 0 <= tid < len(names):
        return names[tid]
    if tid == ThreatMarker.GOAL:
        return "goal"
    p = np.array([st.threat_x[i], st.threat_y[i]])
    if tid < 0 or not np.all(np.isfinite(p)):
        return None
    # A body where the threat is predicted now, or where it was when it was captured (the
    # controller may still hold for an observation the body has since moved on from).
    name = _nearest_body(built, log, p, float(log.ts[i]))
    stamp = float(st.threat_stamp_s[i])
    if name is None and math.isfinite(stamp):
        name = _nearest_body(built, log, p, stamp)
    return name


def _nearest_body(built, log: RunLog, p: np.ndarray, t: float) -> str | None:
    best, best_d = None, NAMING_RADIUS_M
    for name, c, yaw, half in built.static_footprints:
        cs, sn = math.cos(yaw), math.sin(yaw)
        dx, dy = p[0] - c[0], p[1] - c[1]
        lx, ly = abs(cs * dx + sn * dy) - half[0], abs(-sn * dx + cs * dy) - half[1]
        d = math.hypot(max(lx, 0.0), max(ly, 0.0))
        if d < best_d:
            best, best_d = name, d
    for v in built.agents:
        ta, xa = log.series[f"{v.name}_state"]
        k = min(int(np.searchsorted(ta, t)), len(ta) - 1)
        d = max(0.0, math.hypot(p[0] - xa[0, k], p[1] - xa[1, k]) - math.hypot(v.half_length, v.half_width))
        if d < best_d:
            best, best_d = v.name, d
    return best
