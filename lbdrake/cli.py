"""lbdrake command line. Scenario commands take FILE --scenario NAME [--set YAML ...] (overrides
applied in order) [--package-path NAME=DIR ...]; FILE is a path or a package URI
(package://lbdrake/diagrams/blind_corner.yaml). A bad input is one error line and exit status 2.

  run                simulate a scenario; print its outcome; write summary.json, timing.json, the
                     time series, the resolved scenario.yaml, versions.json, plots.png and
                     replay.html to --out (default out/SCENARIO); --meshcat serves it live; --bag [DIR] records a ROS 2
                     bag (MCAP) of it (default OUT/bag)
  safe-speed         v*(s): the highest speed at which the rover can always stop or clear, along its
                     path, for each policy's sensors and each agent class; the site's safe cruise speed
  export             a ROS 2 bag of a finished run (its scenario.yaml run again; checked against summary.json)
  diagram            write the Graphviz picture of the built diagram (.svg, .png or .dot)
  scan               write one scan of every rover lidar (sensor frame, .npz) started at --at
  calibrate-lidars   lidar-lidar extrinsics by NDT from two scans taken at the same time
                     (seed 001 §4.3), from an initial --guess 'x y z roll pitch yaw'
  eval-localization  drive once per --matchers entry; print ME, MAE, MSE, SD and RMSE per axis
                     and heading; write TUM files, plots and the table
  localize           localize a recorded bag (PointCloud2 + Imu (+ NavSatFix)) offline against a
                     --map with the simulation's deskew, scan matcher and EKF; TUM files, statistics
  reproduce          closed-loop studies, one JSON record per trial (resumes): seed003 = its
                     tables 2 and 8 and the V2I latency x loss robustness matrix; family = the
                     scenario family (diagrams/scenario_family.yaml) checked against physics;
                     faults = every single fault x start time x policy on condition 3 and the
                     localization faults on a car-park drive, checked against physics
  sweep              Monte Carlo sweep on Dask: --vary KEY=DIST sampled per trial, results
                     appended to --out/results.csv (--resume continues one), --report when done
  report             outcome maps, distributions and an HTML page for a sweep folder

reproduce and sweep share one trial engine (lbdrake/evaluation/trials.py).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from pathlib import Path

import yaml

from lbdrake.errors import ScenarioError
from lbdrake.paths import add_package_path, parse_package_path
from lbdrake.scenario import load_scenario


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "file", help="scenario file, e.g. diagrams/blind_corner.yaml or package://lbdrake/diagrams/blind_corner.yaml"
    )
    p.add_argument("--scenario", required=True, help="scenario name in FILE")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="YAML",
        help="override as YAML, e.g. 'policy: connected' or 'ego.cruise_speed_mps: 2'; repeatable, applied in order",
    )
    p.add_argument(
        "--package-path",
        dest="package_paths",
        action="append",
        default=[],
        metavar="NAME=DIR",
        help="resolve package://NAME/... (models, scenario files) in DIR; repeatable",
    )


def _add_package_paths(args) -> None:
    """Adds --package-path's packages to this process (FILE may be in one) and to the scenario
    (as its package_paths field, which a sweep's workers read)."""
    folders = {}
    for text in getattr(args, "package_paths", []):
        name, folder = parse_package_path(text)
        add_package_path(name, folder)
        folders[name] = str(Path(folder).expanduser().resolve())
    if folders:
        args.overrides = [yaml.safe_dump({"package_paths": folders}, default_flow_style=True).strip(), *args.overrides]


# --------------------------------------------------------------------------------------------
# Argument checks: each names its argument, before anything is built, simulated or written.

# Parallel trials are processes with a diagram each; more than this per CPU only thrashes.
JOBS_PER_CPU = 4
# Point-cloud files calibrate-lidars reads (lbdrake scan's .npz, numpy's .npy, Open3D's formats).
POINT_FILES = (".npz", ".npy", ".pcd", ".ply", ".xyz", ".xyzn", ".xyzrgb", ".pts")
MAX_NDT_VOXEL_M = 10.0


class _Parser(argparse.ArgumentParser):
    """argparse with the one-line error of every other bad input (argparse prints its usage
    first): a ScenarioError that main() prints."""

    def error(self, message):
        command = self.prog.split(" ", 1)[1] if " " in self.prog else ""
        where = f"{command}: " if command else ""
        raise ScenarioError(f"{where}{message} (see {self.prog} --help)")


def _writable_folder(flag: str, folder: Path) -> None:
    """``folder`` is a folder, or can be made one, that this process may write to. Nothing is
    created here: a bad --out leaves no trace, and a long run does not fail only when it writes."""
    folder = Path(folder).absolute()
    if folder.exists() and not folder.is_dir():
        raise ScenarioError(f"{flag}: '{folder}' exists and is not a folder")
    existing = next(p for p in (folder, *folder.parents) if p.exists())
    if not existing.is_dir():
        raise ScenarioError(f"{flag}: '{folder}' cannot be created: '{existing}' is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ScenarioError(f"{flag}: '{folder}' is not writable (no write permission in '{existing}')")


def _finite(flag: str, v: float, lo: float, hi: float, what: str = "") -> None:
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ScenarioError(f"{flag}: must be in [{lo:g}, {hi:g}]{what}, got {v}")


def _count(flag: str, v: int, hi: int | None = None, why: str = "") -> None:
    if v <= 0 or (hi is not None and v > hi):
        bound = f"in [1, {hi}]{why}" if hi is not None else "> 0"
        raise ScenarioError(f"{flag}: must be {bound}, got {v}")


def _max_jobs() -> int:
    return JOBS_PER_CPU * (os.cpu_count() or 1)


def private_meshcat(host: str = "localhost", live: bool = True):
    """Drake's Meshcat, which records the replay and always runs a web server. Live (``--meshcat``):
    bound to the loopback interface unless the user names another (``--meshcat-host``, warned
    about: Meshcat has no authentication, anyone who reaches the port sees and drives the scene).
    Only recording the replay: its server is started inside a network namespace of its own where
    the OS allows it (``_in_private_network``), so nothing on this machine or beyond can reach it
    and no socket shows; elsewhere on the loopback interface."""
    from pydrake.geometry import Meshcat, MeshcatParams

    if host not in ("localhost", "127.0.0.1", "::1"):
        print(
            f"warning: Meshcat on '{host}' is reachable from other machines without authentication",
            file=sys.stderr,
            flush=True,
        )
    make = lambda: Meshcat(MeshcatParams(host=host))
    if not live:
        # Its "listening at http://..." line would name a server nobody can, or need, reach.
        log = logging.getLogger("drake")
        level = log.level
        log.setLevel(max(level, logging.WARNING))
        try:
            return _in_private_network(make) or make()
        finally:
            log.setLevel(level)
    return make()


# linux/sched.h
_CLONE_NEWNET = 0x40000000


def _in_private_network(make):
    """``make()`` with the calling thread moved into a new, empty network namespace, then moved
    back: the threads ``make`` starts (Meshcat's web server) stay in the private one, the caller
    does not. None, without calling ``make``, where the OS refuses (unshare needs CAP_SYS_ADMIN:
    root, or a container that grants it)."""
    import ctypes
    import ctypes.util

    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
    except OSError:
        return None
    try:
        if libc.unshare(_CLONE_NEWNET) != 0:
            return None
        try:
            return make()
        finally:
            if libc.setns(own, _CLONE_NEWNET) != 0:  # would leave this thread cut off: say so
                raise OSError(
                    ctypes.get_errno(), "could not return to the network namespace after starting the replay recorder"
                )
    finally:
        os.close(own)


def _run(args) -> int:
    from lbdrake.sim.runner import format_outcome, simulate, write_outputs

    scenario = load_scenario(args.file, args.scenario, args.overrides)
    out = Path(args.out or Path("out") / args.scenario)
    _writable_folder("--out", out)
    bag = _bag_config(args.bag, out)
    meshcat = private_meshcat(args.meshcat_host if args.meshcat else "localhost", live=args.meshcat)
    if args.meshcat:
        print(f"Meshcat live at {meshcat.web_url()} (simulating in real time)", flush=True)
    # The bar only on a terminal: a log file or a pipe gets the outcome alone.
    result = simulate(
        scenario,
        name=args.scenario,
        meshcat=meshcat,
        record=True,
        realtime_rate=1.0 if args.meshcat else 0.0,
        bag=bag,
        progress=not args.quiet and sys.stderr.isatty(),
    )
    paths = write_outputs(result, out)
    if bag is not None:
        paths.update(_bag_paths(result.built.bag.path))
    print(format_outcome(result.outcome))
    for k, p in paths.items():
        print(f"  {k:<17} {p}")
    if args.meshcat:
        try:
            input(f"The recording is live at {meshcat.web_url()}; press Enter to exit. ")
        except EOFError:
            pass
    return 0


def _bag_config(text: str | None, out: Path):
    """--bag's BagConfig (None without --bag): OUT/bag, or the folder given; checked now."""
    if text is None:
        return None
    from lbdrake.io.bag_recorder import BagConfig

    bag = BagConfig(path=str(Path(text) if text else out / "bag"))
    bag.validate("--bag")
    return bag


def _safe_speed(args) -> int:
    from lbdrake.evaluation.safe_speed_study import parse_agent_class, run_safe_speed

    _finite("--step", args.step, 0.01, 5.0, " m")
    classes = tuple(parse_agent_class(t) for t in args.agent_classes)
    scenario = load_scenario(args.file, args.scenario, args.overrides)  # bad input fails here, first
    if args.validate:
        from lbdrake.evaluation.safe_speed_validation import check_validation

        _count("--validate", args.validate, 100, " worst-case timings per speed")
        _count("--jobs", args.jobs, 64, " worker processes")
        check_validation(scenario)
    out = Path(args.out or Path("out") / "safe_speed" / args.scenario)
    _writable_folder("--out", out)
    meshcat = private_meshcat(live=False)  # only for safe_speed.html
    lines, paths = run_safe_speed(
        args.file,
        args.scenario,
        args.overrides,
        out,
        args.step,
        meshcat=meshcat,
        extra_classes=classes,
        validate=args.validate,
        jobs=args.jobs,
    )
    print("\n".join(lines))
    if args.sensitivity:
        from lbdrake.evaluation.safe_speed_study import run_sensitivity

        paths += run_sensitivity(args.file, args.scenario, args.overrides, out, max(args.step, 0.25))
    for p in paths:
        print(f"  wrote {p}")
    return 0


def _export(args) -> int:
    """Re-runs a run folder's resolved scenario with a bag recorder. Same scenario and seed give
    the same run, so the bag is that run's; the re-run's outcome is checked against summary.json."""
    import json

    from lbdrake.scenario import load_yaml
    from lbdrake.sim.outcome import TIMING_FIELDS
    from lbdrake.sim.runner import format_outcome, simulate

    run = Path(args.dir)
    resolved, summary_file = run / "scenario.yaml", run / "summary.json"
    if not resolved.is_file() or not summary_file.is_file():
        raise ScenarioError(
            f"export: '{run}' is not a run folder (no scenario.yaml and summary.json: the --out of lbdrake run)"
        )
    names = list(load_yaml(resolved.read_text()) or {})
    if len(names) != 1:
        raise ScenarioError(f"export: {resolved}: expected the one resolved scenario of a run, found {len(names)}")
    scenario = load_scenario(resolved, names[0])
    bag = _bag_config(args.bag or "", run)
    result = simulate(scenario, name=names[0], bag=bag, progress=sys.stderr.isatty())
    again = {k: v for k, v in result.outcome.to_json().items() if k not in TIMING_FIELDS}
    recorded = json.loads(summary_file.read_text())
    print(format_outcome(result.outcome))
    for k, p in _bag_paths(result.built.bag.path).items():
        print(f"  {k:<17} {p}")
    if again != recorded:
        differ = sorted(k for k in set(again) | set(recorded) if again.get(k) != recorded.get(k))
        print(
            f"lbdrake: warning: the re-run differs from {summary_file} in {', '.join(differ)} (run with "
            f"another lbdrake version? see its versions.json)",
            file=sys.stderr,
        )
        return 1
    return 0


def _bag_paths(bag: Path) -> dict:
    from lbdrake.io.stages import PRIOR_MAP_FILE

    paths = {"bag": bag}
    if (bag / PRIOR_MAP_FILE).exists():
        paths["prior_map"] = bag / PRIOR_MAP_FILE
    return paths


def _diagram(args) -> int:
    import pydot

    from lbdrake.builder import build

    scenario = load_scenario(args.file, args.scenario, args.overrides)
    out = Path(args.out)
    fmt = out.suffix.lstrip(".") or "svg"
    if fmt not in pydot.Dot().formats:
        raise ScenarioError(f"--out: unknown picture format '{out.suffix}' (.svg, .png, .dot, .pdf, ...)")
    if out.is_dir():
        raise ScenarioError(f"--out: '{out}' is a folder; name the picture file, e.g. diagram.svg")
    _writable_folder("--out", out.parent)
    built = build(scenario)
    dot = built.diagram.GetGraphvizString(max_depth=1)
    out.parent.mkdir(parents=True, exist_ok=True)
    (graph,) = pydot.graph_from_dot_data(dot)
    if out.suffix == ".dot":
        out.write_text(dot)
    else:
        graph.write(str(out), format=fmt)
    print(f"wrote {out}")
    return 0


def _scan(args) -> int:
    import numpy as np
    from pydrake.systems.analysis import Simulator

    from lbdrake.builder import build

    # The scan is the point here, whatever reads it in the scenario's own loop.
    scenario = load_scenario(
        args.file, args.scenario, list(args.overrides) + ["simulation.always_simulate_lidar: true"]
    )
    _finite(
        "--at",
        args.at,
        0.0,
        scenario.simulation.duration_s,
        " s (from the start to the scenario's simulation.duration_s)",
    )
    _writable_folder("--out", Path(args.out))
    built = build(scenario)
    sim = Simulator(built.diagram)
    ctx = sim.get_mutable_context()
    built.set_initial_conditions(ctx)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # A scan is published at the first slice after its revolution: run until each has one
    # that started at or after --at.
    period = max(lidar.spec.rotation_rate_hz**-1 for lidar in built.lidars)
    sim.AdvanceTo(args.at + period * 1.05 + 0.01)
    for lidar in built.lidars:
        scan = lidar.GetOutputPort("scan").Eval(lidar.GetMyContextFromRoot(ctx))
        path = out / f"{lidar.get_name()}.npz"
        X = scan.X_WS_start.GetAsMatrix4()
        np.savez_compressed(
            path,
            xyz=scan.xyz,
            intensity=scan.intensity,
            ring=scan.ring,
            time=scan.time,
            range=scan.range,
            stamp=scan.stamp,
            X_WS_start=X,
            X_BS=lidar.X_BS.GetAsMatrix4(),
        )
        print(f"{lidar.get_name()}: {len(scan)} points from t = {scan.stamp:.3f} s -> {path}")
    return 0


def _calibrate(args) -> int:
    import numpy as np
    from pydrake.math import RigidTransform, RollPitchYaw

    from lbdrake.calibration.lidar_calibration import calibrate_lidar_pair, load_points

    try:
        guess = [float(v) for v in args.guess.split()]
    except ValueError:
        guess = []
    if len(guess) != 6 or not all(map(math.isfinite, guess)):
        raise ScenarioError(
            f"--guess: expected 'x y z roll pitch yaw' (m, deg), six finite numbers, got '{args.guess}'"
        )
    _finite("--voxel", args.voxel, 1e-3, MAX_NDT_VOXEL_M, " m (NDT voxel size; seed 001: 0.5)")
    X_guess = RigidTransform(RollPitchYaw(np.radians(guess[3:])), guess[:3])
    source, target = _read_scan("source", args.source, load_points), _read_scan("target", args.target, load_points)
    result = calibrate_lidar_pair(source, target, X_guess, ndt_voxel_m=args.voxel)
    print(result.describe())
    return 0


def _read_scan(what: str, path: str, load_points):
    """The (N, 3) finite points of a scan file, or a ScenarioError naming the argument."""
    import numpy as np

    p = Path(path)
    if not p.is_file():
        raise ScenarioError(f"{what}: no such scan file '{path}'")
    if p.suffix.lower() not in POINT_FILES:
        raise ScenarioError(f"{what}: '{path}' is not a scan file ({', '.join(POINT_FILES)})")
    try:
        points = load_points(p)
    except (OSError, ValueError, KeyError, EOFError) as e:
        reason = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ScenarioError(f"{what}: cannot read the scan '{path}': {reason}") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10 or not np.isfinite(points).all():
        raise ScenarioError(
            f"{what}: '{path}' holds {points.shape} values, expected at least 10 finite [x, y, z] points"
        )
    return points


def _eval_localization(args) -> int:
    from lbdrake.estimation.scan_matcher import MATCHERS
    from lbdrake.evaluation.localization import evaluate, format_table

    matchers = [m.strip() for m in args.matchers.split(",") if m.strip()]
    for m in matchers:
        if m != "none" and m not in MATCHERS:
            raise ScenarioError(f"--matchers: unknown matcher '{m}' (one of {', '.join(MATCHERS)}, or none)")
    load_scenario(args.file, args.scenario, args.overrides)  # bad input fails here, first
    out = Path(args.out or Path("out") / "localization" / args.scenario)
    _writable_folder("--out", out)
    rows = evaluate(args.file, args.scenario, matchers, args.overrides, out)
    table = format_table(rows)
    print(table)
    (out / "table.txt").write_text(table + "\n")
    print(f"  wrote {out}/<matcher>/{{truth,estimate}}.tum, path.png, error.png, stats.json and {out}/table.txt")
    return 0


def _localize(args) -> int:
    from lbdrake.evaluation.localize_bag import localize, offline_config, parse_origin, parse_pose
    from lbdrake.io.bag_reader import Topics

    cfg = offline_config(args.config, args.scenario, args.overrides)
    if args.extrinsics is not None:
        cfg.X_BS = parse_pose("--extrinsics", args.extrinsics)
    initial = parse_pose("--initial-pose", args.initial_pose) if args.initial_pose is not None else None
    origin = parse_origin("--origin", args.origin) if args.origin is not None else None
    out = Path(args.out)
    _writable_folder("--out", out)
    topics = Topics(args.lidar_topic, args.imu_topic, args.gnss_topic, args.truth_topic)
    summary = localize(args.bag, args.map, out, topics, cfg, initial, origin)
    if "table" in summary:
        print(summary["table"])
    print(
        f"  {summary['scans']} scans, {summary['scans_registered']:.0f} registered ({summary['scan_accepted']:.0f} matches used, "
        f"{summary['scan_gated_by_ekf']:.0f} gated, {summary['matcher_rejected']:.0f} rejected), "
        f"{summary['imu_samples']} IMU samples, {summary['gnss_fixes']} GNSS fixes; wrote {out}/estimate.tum"
        + (", truth.tum, path.png, error.png, stats.json, table.txt" if "table" in summary else ", stats.json")
    )
    if summary["scans_registered"] < summary["scans"]:
        print(
            f"lbdrake: warning: {summary['scans'] - summary['scans_registered']:.0f} of the bag's scans were not "
            f"registered (the recording ended before their turn?)",
            file=sys.stderr,
        )
    return 0


def _reproduce_family(args) -> int:
    from lbdrake.evaluation import family

    names = [c.name for c in family.CASES]
    only = None if args.only is None else [n.strip() for n in args.only.split(",") if n.strip()]
    for n in only or ():
        if n not in names:
            raise ScenarioError(f"--only: unknown family case '{n}' (see diagrams/{family.FAMILY_FILE})")
    _count("--jobs", args.jobs, _max_jobs(), f" ({JOBS_PER_CPU} per CPU)")
    cases = [c for c in family.CASES if only is None or c.name in only]
    out = Path(args.out or "out/family")
    _writable_folder("--out", out)
    records = family.run_family(out, cases, jobs=args.jobs, progress=lambda m: print(m, flush=True))
    table, totals = family.format_family(records, family.expectations(cases))
    out.mkdir(parents=True, exist_ok=True)
    (out / "report.txt").write_text(table + "\n")
    print()
    print(table)
    print(f"\nEvery trial's record is in {out}/<stack>/<case>.json; the table in {out}/report.txt.")
    return 0


def _reproduce_faults(args) -> int:
    from lbdrake.evaluation import fault_matrix

    if args.only is not None:
        raise ScenarioError("--only: the fault matrix runs as a whole (it resumes: finished runs are kept)")
    _count("--jobs", args.jobs, _max_jobs(), f" ({JOBS_PER_CPU} per CPU)")
    out = Path(args.out or "out/faults")
    _writable_folder("--out", out)
    trials, records = fault_matrix.run_matrix(out, jobs=args.jobs, progress=lambda m: print(m, flush=True))
    table, _ = fault_matrix.format_matrix(trials, records)
    (out / "report.txt").write_text(table + "\n")
    print()
    print(table)
    print(f"\nEvery run's record is in {out}/<site>/...json; the tables in {out}/report.txt.")
    return 0


def _reproduce(args) -> int:
    from lbdrake.evaluation import seed003

    if args.paper == "family":
        return _reproduce_family(args)
    if args.paper == "faults":
        return _reproduce_faults(args)
    if args.paper != "seed003":
        raise ScenarioError(f"reproduce: unknown study '{args.paper}' (available: seed003, family, faults)")
    args.out = args.out or "out/seed003"
    parts = seed003.PARTS if args.only is None else tuple(p.strip() for p in args.only.split(","))
    for p in parts:
        if p not in seed003.PARTS:
            raise ScenarioError(f"--only: unknown part '{p}' (one of {', '.join(seed003.PARTS)})")
    _count("--trials", args.trials)
    _count("--matrix-trials", args.matrix_trials)
    _count("--jobs", args.jobs, _max_jobs(), f" ({JOBS_PER_CPU} per CPU)")
    models = tuple(m.strip() for m in args.rc_speeds.split(",") if m.strip())
    for m in models:
        if m not in seed003.RC_SPEED_MODELS:
            raise ScenarioError(f"--rc-speeds: unknown model '{m}' (one of {', '.join(seed003.RC_SPEED_MODELS)})")
    out = Path(args.out)
    _writable_folder("--out", out)
    report = seed003.reproduce(
        out,
        parts,
        args.trials,
        args.matrix_trials,
        args.jobs,
        progress=lambda m: print(m, flush=True),
        rc_speed_models=models,
    )
    print()
    print(report)
    print(
        f"\nEvery trial's record is in {out}/<part>/<trial>.json; the tables in {out}/report.txt. "
        f"Run again to resume: finished trials are not repeated."
    )
    return 0


def _sweep(args) -> int:
    from lbdrake.evaluation.report import check_map_keys, parse_map, write_report
    from lbdrake.evaluation.sweep import SweepPlan, parse_vary, sweep

    _count("--trials", args.trials)
    _count("--workers", args.workers, _max_jobs(), f" ({JOBS_PER_CPU} per CPU)")
    if args.seed < 0:
        raise ScenarioError(f"--seed: must be >= 0 (a seed of numpy's generators), got {args.seed}")
    _writable_folder("--out", Path(args.out))
    plan = SweepPlan(
        file=args.file,
        scenario=args.scenario,
        sets=tuple(args.overrides),
        vary=parse_vary(args.vary),
        trials=args.trials,
        seed=args.seed,
    )
    maps = [parse_map(m) for m in args.maps]
    check_map_keys(maps, [k for k in plan.vary if k != "policy"])  # fails now, not after the sweep
    sweep(
        plan,
        Path(args.out),
        workers=args.workers,
        scheduler=args.scheduler,
        resume=args.resume,
        progress=not args.no_progress,
        log=lambda m: print(m, flush=True),
    )
    if args.report:
        for p in write_report(Path(args.out), maps):
            print(f"  wrote {p}")
    return 0


def _report(args) -> int:
    from lbdrake.evaluation.report import parse_map, write_report

    folder = Path(args.dir)
    if not folder.is_dir():
        raise ScenarioError(f"report: '{folder}' is not a folder (the sweep's --out)")
    _writable_folder("report", folder)
    paths = write_report(folder, [parse_map(m) for m in args.maps])
    for p in paths:
        print(f"  wrote {p}")
    return 0


def main(argv=None) -> int:
    try:
        args = _parser().parse_args(argv)
        if args.verbose:
            # pydrake passes the "drake" logger's level on to Drake's C++ log.
            logging.basicConfig(level=logging.DEBUG, format="%(levelname)s %(name)s: %(message)s")
            logging.getLogger("drake").setLevel(logging.DEBUG)
        _add_package_paths(args)
        return args.func(args)
    except ScenarioError as e:
        print(f"lbdrake: error: {e}", file=sys.stderr)
        return 2


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lbdrake", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="debug logging (lbdrake, Drake, Dask) on stderr; before the command: lbdrake -v run ...",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_scenario_commands(sub)
    _add_evaluation_commands(sub)
    return parser


def _add_safe_speed_command(sub) -> None:
    ss = sub.add_parser(
        "safe-speed", help="the highest speed at which the rover can always stop or clear, along its path, per policy"
    )
    _add_scenario_args(ss)
    ss.add_argument("--out", help="output folder (default out/safe_speed/SCENARIO)")
    ss.add_argument("--step", type=float, default=0.1, help="spacing of the positions along the path (m, default 0.1)")
    ss.add_argument(
        "--agent-class",
        dest="agent_classes",
        action="append",
        default=[],
        metavar="NAME:HEIGHT_M:SPEED_MPS[:HALF_WIDTH_M]",
        help="an agent class besides the scenario's agents, e.g. walker:1.7:1.5 (repeatable)",
    )
    ss.add_argument(
        "--sensitivity",
        action="store_true",
        help="also the site's safe speed over the wall setback, lidar mount height and preset, "
        "V2I latency and friction (sensitivity.csv, one plot each)",
    )
    ss.add_argument(
        "--validate",
        type=int,
        default=0,
        metavar="N",
        help="also check the physical limit in closed loop: sensor-level runs of each policy at 0.9 and 1.2 x it, "
        "the scenario's agent at N worst-case timings each (validation.csv; resumes)",
    )
    ss.add_argument("--jobs", type=int, default=2, help="worker processes for --validate (default 2)")
    ss.set_defaults(func=_safe_speed)


def _add_scenario_commands(sub) -> None:
    run = sub.add_parser(
        "run", help="simulate a scenario, print the outcome, write summary, time series and replay.html"
    )
    _add_scenario_args(run)
    run.add_argument("--out", help="output folder (default out/SCENARIO)")
    run.add_argument("--meshcat", action="store_true", help="serve Meshcat live and print its URL")
    run.add_argument(
        "--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)"
    )
    run.add_argument(
        "--meshcat-host",
        default="localhost",
        help="interface Meshcat listens on with --meshcat (default localhost; another one "
        "exposes it, unauthenticated, to the network)",
    )
    run.add_argument(
        "--bag",
        nargs="?",
        const="",
        default=None,
        metavar="DIR",
        help="also record a ROS 2 bag (rosbag2, MCAP) of the run into DIR (default OUT/bag; "
        "must not exist), with prior_map.pcd when localization runs",
    )
    run.set_defaults(func=_run)
    _add_safe_speed_command(sub)
    exp = sub.add_parser("export", help="record a ROS 2 bag of a finished run: its resolved scenario.yaml run again")
    exp.add_argument("dir", help="the run's --out folder (holds scenario.yaml and summary.json)")
    exp.add_argument("--bag", default=None, metavar="DIR", help="bag folder (default DIR/bag; must not exist)")
    exp.set_defaults(func=_export)
    dia = sub.add_parser("diagram", help="write the Graphviz picture of the built diagram")
    _add_scenario_args(dia)
    dia.add_argument("--out", required=True, help="output file (.svg, .png or .dot)")
    dia.set_defaults(func=_diagram)
    scan = sub.add_parser("scan", help="write one scan of every rover lidar (sensor frame) as .npz")
    _add_scenario_args(scan)
    scan.add_argument("--at", type=float, default=0.0, help="simulation time of the scan start (s)")
    scan.add_argument("--out", required=True, help="output folder")
    scan.set_defaults(func=_scan)
    cal = sub.add_parser(
        "calibrate-lidars",
        help="lidar-lidar extrinsics by NDT (seed 001 §4.3): pose of SOURCE's frame in TARGET's frame",
    )
    cal.add_argument("source", help="scan of the source lidar (.npz from 'lbdrake scan', .pcd, .ply, .npy)")
    cal.add_argument("target", help="scan of the target lidar, taken at the same time")
    cal.add_argument("--guess", required=True, help="initial X_TS as 'x y z roll pitch yaw' (m, deg)")
    cal.add_argument("--voxel", type=float, default=0.5, help="NDT voxel size (m), seed 001: 0.5")
    cal.set_defaults(func=_calibrate)
    ev = sub.add_parser(
        "eval-localization",
        help="run the drive per matcher; print ME, MAE, MSE, SD, RMSE per axis and heading; write TUM files and plots",
    )
    _add_scenario_args(ev)
    ev.add_argument(
        "--matchers",
        default="ndt,icp,gicp",
        help="comma-separated: ndt, icp, icp_plane, gicp, ndt_icp, or none (INS/GNSS only)",
    )
    ev.add_argument("--out", help="output folder (default out/localization/SCENARIO)")
    ev.set_defaults(func=_eval_localization)


def _add_evaluation_commands(sub) -> None:
    _add_localize_command(sub)
    rep = sub.add_parser(
        "reproduce",
        help="reproduce a study in closed loop: seed003 = tables 2 and 8 "
        "and the V2I latency x loss robustness matrix; family = the "
        "scenario family checked against physics; faults = the fault "
        "matrix",
    )
    rep.add_argument("paper", help="seed003, family or faults")
    rep.add_argument(
        "--only",
        help="seed003: comma-separated parts: table2, table8, matrix (default all); "
        "family: comma-separated case names (default all)",
    )
    rep.add_argument("--trials", type=int, default=10, help="trials per condition / case (paper: 10)")
    rep.add_argument(
        "--rc-speeds",
        default="normal,table1",
        help="table 2's RC car speeds: normal = drawn from N(2.975, 0.681) m/s, table1 = "
        "table 1's ten trial means; comma-separated (default both)",
    )
    rep.add_argument("--matrix-trials", type=int, default=3, help="trials per matrix cell")
    rep.add_argument(
        "--jobs",
        type=int,
        default=max(1, min(2, os.cpu_count() or 1)),
        help="trials run in parallel, one process each (default: up to 2)",
    )
    rep.add_argument("--out", default=None, help="results folder (resumes from what is there; default out/PAPER)")
    rep.set_defaults(func=_reproduce)
    sw = sub.add_parser(
        "sweep",
        help="Monte Carlo sweep on Dask: sampled overrides per trial, one "
        "diagram per trial, results appended to DIR/results.csv",
    )
    _add_scenario_args(sw)
    sw.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="KEY=DIST",
        help="e.g. 'agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)', "
        "'v2i.latency_s=uniform(0, 0.5)', 'policy=choice(onboard, connected)', 'seed=randint(0, 9)'",
    )
    sw.add_argument("--trials", type=int, required=True)
    sw.add_argument("--workers", type=int, default=2, help="local Dask worker processes (default 2)")
    sw.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://host:8786)")
    sw.add_argument("--seed", type=int, default=0, help="sweep seed: trial i samples with [seed, i], runs seed + i")
    sw.add_argument("--out", required=True, help="results folder")
    sw.add_argument("--resume", action="store_true", help="continue the sweep in --out, skipping recorded trials")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--report", action="store_true", help="write the report (lbdrake report) when done")
    map_help = (
        "outcome map 'KEY_X,KEY_Y[,collision|cleared|stopped]' over two --vary keys, one panel per "
        "policy (repeatable; default: collision rate over the first two numeric keys)"
    )
    sw.add_argument("--map", dest="maps", action="append", default=[], metavar="X,Y[,RATE]", help=map_help)
    sw.set_defaults(func=_sweep)
    rp = sub.add_parser("report", help="plots and an HTML page for a sweep folder")
    rp.add_argument("dir", help="the sweep's --out folder")
    rp.add_argument("--map", dest="maps", action="append", default=[], metavar="X,Y[,RATE]", help=map_help)
    rp.set_defaults(func=_report)


def _add_localize_command(sub) -> None:
    loc = sub.add_parser(
        "localize",
        help="localize a recorded bag offline against a map (the simulation's "
        "deskew, scan matcher and EKF); TUM files and statistics",
    )
    loc.add_argument("bag", help="ROS 2 bag folder (MCAP or SQLite storage) or ROS 1 .bag")
    loc.add_argument("--map", required=True, help="prior map point cloud (.pcd, .ply)")
    loc.add_argument(
        "--config",
        help="scenario file whose EKF, matcher, IMU grade, lidar mount and GNSS zones "
        "to use (default: lbdrake's defaults)",
    )
    loc.add_argument("--scenario", help="scenario name in --config")
    loc.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="YAML",
        help="override of the --config scenario, as in run",
    )
    for kind, what in (
        ("lidar", "sensor_msgs/msg/PointCloud2"),
        ("imu", "sensor_msgs/msg/Imu"),
        ("gnss", "sensor_msgs/msg/NavSatFix"),
    ):
        loc.add_argument(f"--{kind}-topic", help=f"{what} topic (default: the only one in the bag)")
    loc.add_argument("--truth-topic", help="ground-truth nav_msgs/msg/Odometry topic: truth.tum and the statistics")
    loc.add_argument(
        "--extrinsics",
        help="lidar mount X_BS as 'x y z roll pitch yaw' (m, deg; default --config's, else the bag's /tf_static)",
    )
    loc.add_argument("--initial-pose", help="start pose 'x y z roll pitch yaw' (m, deg; default the truth's first)")
    loc.add_argument(
        "--origin",
        help="'latitude longitude altitude' of the map frame's origin, for NavSatFix "
        "(default: the bag's metadata, else lbdrake's LocalOrigin)",
    )
    loc.add_argument("--out", required=True, help="output folder")
    loc.set_defaults(func=_localize)


if __name__ == "__main__":
    sys.exit(main())
