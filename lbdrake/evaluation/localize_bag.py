"""``lbdrake localize BAG --map MAP.pcd``: localizes a recording offline with the same blocks the
simulation runs, in a Drake diagram fed by the bag: ``BagSource`` (lbdrake/io/bag_source.py) ->
``Deskew`` (when the points carry their times) -> ``ScanMatcher`` against the map -> ``Ekf``
(IMU, scan poses, GNSS), simulated with Drake's Simulator to the recording's end. Writes
``estimate.tum`` (and ``truth.tum``, the plots and the statistics of ``eval-localization`` when a
ground-truth Odometry topic is given) and ``stats.json`` / ``table.txt``.

The settings of the blocks (EKF, matcher, IMU grade, lidar mount, GNSS outage zones) are a
scenario's (``--config FILE --scenario NAME``) or lbdrake's defaults."""

from __future__ import annotations

import dataclasses as dc
import json
import math
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from lbdrake.errors import ScenarioError
from lbdrake.estimation.ekf import Ekf, EkfConfig, EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics, ScanMatcher, ScanMatcherConfig
from lbdrake.estimation.stages import check_map_covers_path
from lbdrake.evaluation.localization import errors, format_table, outage_mask, plot, stats, write_tum
from lbdrake.io.bag_reader import Recording, Topics, read_recording
from lbdrake.io.bag_source import BagSource, BagSourceConfig
from lbdrake.io.map_file import read_map_file
from lbdrake.io.ros_messages import LocalOrigin
from lbdrake.perception.deskew import Deskew
from lbdrake.sensors.imu import ImuConfig


@dc.dataclass
class OfflineConfig:
    """What the offline diagram's blocks are set up with."""

    imu: ImuConfig = dc.field(default_factory=ImuConfig)  # grade and noise scale (process noise)
    scan_matcher: ScanMatcherConfig = dc.field(default_factory=ScanMatcherConfig)
    ekf: EkfConfig = dc.field(default_factory=EkfConfig)
    source: BagSourceConfig = dc.field(default_factory=BagSourceConfig)
    X_BS: RigidTransform | None = None  # lidar mount (body <- sensor)
    nonholonomic_point_B: tuple = (0.0, 0.0, 0.0)
    gnss_zones: list = dc.field(default_factory=list)  # outage zones, for the statistics
    gnss_sigma: tuple = (1.0, 2.0)  # fixes without a covariance
    # The matcher runs this long after a scan's end (the live diagram: a slice and 1 ms after).
    match_delay_s: float = 1e-3


@dc.dataclass
class OfflineResult:
    recording: Recording
    t: np.ndarray  # estimate log times (s since the recording's origin)
    estimate: np.ndarray  # (6, N) [x, y, z, roll, pitch, yaw]
    innovation: np.ndarray  # EkfInnovation at the end
    diagnostics: np.ndarray  # (len(MatcherDiagnostics), N)


def offline_config(config_file=None, scenario: str | None = None, overrides=()) -> OfflineConfig:
    """The blocks' settings from a scenario (its EKF, matcher, IMU, first lidar's mount, the
    rover's rear axle, GNSS zones and sigmas), or the defaults without one."""
    from lbdrake.scenario import Scenario, load_scenario

    if config_file is None:
        if scenario is not None or overrides:
            raise ScenarioError("--scenario and --set need --config FILE")
        s = Scenario()
        return OfflineConfig(s.ego.imu, s.scan_matcher, s.ekf)
    if scenario is None:
        raise ScenarioError(f"--config {config_file}: needs --scenario NAME")
    s = load_scenario(config_file, scenario, overrides)
    d = s.ego.dynamics
    g = s.gnss
    return OfflineConfig(
        s.ego.imu,
        s.scan_matcher,
        s.ekf,
        X_BS=s.ego.lidars[0].mount.transform(),
        nonholonomic_point_B=(-(d.wheelbase_m - d.cg_to_front_axle_m), 0.0, 0.0),
        gnss_zones=list(g.zones),
        gnss_sigma=(g.sigma_horizontal_m, g.sigma_vertical_m),
    )


def parse_pose(flag: str, text: str) -> RigidTransform:
    """'x y z roll pitch yaw' (m, deg) -> RigidTransform."""
    try:
        v = [float(x) for x in text.split()]
    except ValueError:
        v = []
    if len(v) != 6 or not all(map(math.isfinite, v)):
        raise ScenarioError(f"{flag}: expected 'x y z roll pitch yaw' (m, deg), six finite numbers, got '{text}'")
    return RigidTransform(RollPitchYaw(np.radians(v[3:])), v[:3])


def parse_origin(flag: str, text: str) -> LocalOrigin:
    """'latitude longitude altitude' (deg, deg, m) -> LocalOrigin."""
    try:
        v = [float(x) for x in text.split()]
    except ValueError:
        v = []
    if len(v) != 3 or not all(map(math.isfinite, v)) or abs(v[0]) > 90 or abs(v[1]) > 180:
        raise ScenarioError(f"{flag}: expected 'latitude longitude altitude' (deg, deg, m), got '{text}'")
    return LocalOrigin(*v)


def initial_state(rec: Recording, initial_pose: RigidTransform | None):
    """(X_WB0, v_W0): --initial-pose (at rest), else the ground truth's first sample."""
    if initial_pose is not None:
        return initial_pose, np.zeros(3)
    if not len(rec.truth_t):
        raise ScenarioError(
            f"{rec.path}: the EKF needs a start pose: give --truth-topic (its first pose) "
            f"or --initial-pose 'x y z roll pitch yaw'"
        )
    p = rec.truth_pose[:, 0]
    return RigidTransform(RollPitchYaw(p[3:6]), p[:3]), rec.truth_v_W[:, 0]


def _connect_log(builder, port, period: float, name: str) -> VectorLogSink:
    sink = builder.AddSystem(VectorLogSink(port.size(), period))
    sink.set_name(f"log_{name}")
    builder.Connect(port, sink.get_input_port())
    return sink


def build_offline(rec: Recording, prior, cfg: OfflineConfig, X_WB0: RigidTransform, v_W0):
    """The diagram: bag source, deskew (if the scans carry point times), scan matcher, EKF, logs.
    Returns (diagram, {name: system})."""
    builder = DiagramBuilder()
    source = builder.AddSystem(BagSource(rec, cfg.source))
    tick = source.tick_s
    ekf = builder.AddSystem(
        Ekf(
            cfg.ekf,
            cfg.imu.grade,
            1.0 / tick,
            X_WB0,
            v_W0,
            imu_noise_scale=cfg.imu.noise_scale,
            nonholonomic_point_B=cfg.nonholonomic_point_B,
        )
    )
    builder.Connect(source.GetOutputPort("imu"), ekf.GetInputPort("imu"))
    builder.Connect(source.GetOutputPort("gnss"), ekf.GetInputPort("gnss"))
    scan = source.GetOutputPort("scan")
    if rec.point_time:
        deskew = builder.AddSystem(Deskew(cfg.X_BS, name="lidar_deskew"))
        builder.Connect(scan, deskew.GetInputPort("scan"))
        builder.Connect(ekf.GetOutputPort("ego_state"), deskew.GetInputPort("ego_state"))
        scan = deskew.GetOutputPort("scan")
    # The matcher looks at every source tick and registers each new scan once (it skips a stamp
    # it has matched): a recording's scans come when they come, not on a fixed grid (a grid at
    # the median period drops scans of a lidar whose spin rate or stamps wander).
    matcher = builder.AddSystem(ScanMatcher(cfg.scan_matcher, prior, cfg.X_BS, tick, offset_s=cfg.match_delay_s % tick))
    builder.Connect(scan, matcher.GetInputPort("scan"))
    builder.Connect(ekf.GetOutputPort("pose"), matcher.GetInputPort("guess"))
    builder.Connect(matcher.GetOutputPort("measurement"), ekf.GetInputPort("scan_pose"))
    builder.Connect(matcher.GetOutputPort("covariance"), ekf.GetInputPort("scan_covariance"))
    logs = {
        "ekf_pose": _connect_log(builder, ekf.GetOutputPort("pose"), tick, "ekf_pose"),
        "scan_match_diagnostics": _connect_log(
            builder, matcher.GetOutputPort("diagnostics"), tick, "scan_match_diagnostics"
        ),
    }
    diagram = builder.Build()
    diagram.set_name("localize_bag")
    return diagram, {"source": source, "ekf": ekf, "matcher": matcher, **logs}


def run_offline(rec: Recording, prior, cfg: OfflineConfig, initial_pose: RigidTransform | None = None) -> OfflineResult:
    """Simulates the offline diagram to the recording's end."""
    X_WB0, v_W0 = initial_state(rec, initial_pose)
    check_map_covers_path(prior, [X_WB0.translation()[:2]])
    diagram, parts = build_offline(rec, prior, cfg, X_WB0, v_W0)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    simulator.AdvanceTo(rec.end_s + parts["source"].tick_s)
    log = parts["ekf_pose"].FindLog(context)
    ekf = parts["ekf"]
    innovation = ekf.GetOutputPort("innovation").Eval(ekf.GetMyContextFromRoot(context)).copy()
    diag = parts["scan_match_diagnostics"].FindLog(context).data().copy()
    return OfflineResult(rec, log.sample_times().copy(), log.data().copy(), innovation, diag)


def estimate_at(result: OfflineResult, t: np.ndarray) -> np.ndarray:
    """(6, len(t)) the logged estimate interpolated at times t (angles unwrapped)."""
    est = result.estimate.copy()
    est[3:6] = np.unwrap(est[3:6], axis=1)
    out = np.array([np.interp(t, result.t, row) for row in est])
    out[3:6] = (out[3:6] + math.pi) % (2 * math.pi) - math.pi
    return out


def localize(
    bag,
    map_path,
    out: Path,
    topics: Topics = Topics(),
    cfg: OfflineConfig | None = None,
    initial_pose: RigidTransform | None = None,
    origin: LocalOrigin | None = None,
) -> dict:
    """Reads and checks everything, localizes, writes the outputs; returns the summary. The
    lidar mount: ``cfg.X_BS``, else the bag's /tf_static."""
    cfg = dc.replace(cfg or OfflineConfig())
    cfg.source.validate("source")
    prior = read_map_file(map_path)
    rec = read_recording(bag, topics, origin=origin, gnss_sigma=cfg.gnss_sigma)
    if cfg.X_BS is None:
        if rec.lidar_mount is None:
            raise ScenarioError(
                f"{rec.path}: the lidar's mount is unknown (no /tf_static transform to the clouds' "
                f"frame '{rec.scans[0].sensor}'): give --extrinsics 'x y z roll pitch yaw' or "
                f"--config FILE --scenario NAME"
            )
        cfg.X_BS = rec.lidar_mount
    if not 1.0 / rec.imu_period_s >= cfg.ekf.min_imu_rate_hz:
        raise ScenarioError(
            f"{rec.path}: topic '{rec.topics['imu']}' (IMU): {1.0 / rec.imu_period_s:.1f} Hz is "
            f"below the EKF's {cfg.ekf.min_imu_rate_hz:g} Hz"
        )
    result = run_offline(rec, prior, cfg, initial_pose)
    return write_results(result, cfg, Path(out))


def write_results(result: OfflineResult, cfg: OfflineConfig, out: Path) -> dict:
    """estimate.tum; with ground truth also truth.tum, path.png, error.png and the statistics
    (stats.json, table.txt) of eval-localization."""
    rec = result.recording
    out.mkdir(parents=True, exist_ok=True)
    diag = MatcherDiagnostics(result.diagnostics)
    inn = EkfInnovation(result.innovation)
    ms = diag.compute_ms
    summary = {
        "bag": str(rec.path),
        "topics": rec.topics,
        "scans": len(rec.scans),
        "imu_samples": len(rec.imu),
        "gnss_fixes": len(rec.gnss),
        "deskewed": rec.point_time,
        "duration_s": rec.end_s,
        "scan_accepted": float(inn.scan_accepted),
        "scan_gated_by_ekf": float(inn.scan_gated),
        "matcher_rejected": float(diag.rejected_count[-1]),
        # Every scan of the bag registered once (accepted or rejected by the matcher's gates).
        "scans_registered": float(diag.accepted_count[-1] + diag.rejected_count[-1]),
        "matcher_median_ms": float(np.median(ms[ms > 0])) if np.any(ms > 0) else None,
        "gnss_accepted": float(inn.gnss_accepted),
        "gnss_gated": float(inn.gnss_gated),
        "runs": [],
    }
    if not len(rec.truth_t):
        write_tum(out / "estimate.tum", result.t, result.estimate)
        (out / "stats.json").write_text(json.dumps(summary, indent=2) + "\n")
        return summary
    t = rec.truth_t
    series = {"ekf_pose": (t, estimate_at(result, t)), "truth_pose": (t, rec.truth_pose)}
    t, est, truth, e = errors(series)
    write_tum(out / "truth.tum", t, truth)
    write_tum(out / "estimate.tum", t, est)
    plot(out, "offline", t, est, truth, e, cfg.gnss_zones)
    rows = [stats("offline all", e)]
    mask = outage_mask(truth, cfg.gnss_zones) if cfg.gnss_zones else None
    if mask is not None and mask.any():
        rows.append(stats("offline GNSS outage", e, mask))
    summary["runs"] = [r.to_json() for r in rows]
    (out / "stats.json").write_text(json.dumps(summary, indent=2) + "\n")
    table = format_table(rows)
    (out / "table.txt").write_text(table + "\n")
    summary["table"] = table
    return summary
