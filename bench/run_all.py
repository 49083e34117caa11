"""The benchmark table of issue 15's goals: every cost next to its baseline, measured in the same
run, and whether the goal is met.

    .venv/bin/python bench/run_all.py [--repeat N] [--sweep-trials N] [--sensor-sweep-trials N]
                                      [--skip-sweep] [--profile-only]

[5] kernels: lidar throughput vs one bare Open3D cast_rays call on the same rays; a full stereo
frame's share of real time; the scan matcher's median time per scan in the car-park drive and
its accuracy (plus cold-guess registrations vs the bare Open3D calls, and the EKF step).
[1] closed-loop real-time factor of condition 3 connected, full fidelity and fast sensor mode
(and the oracle reference). [2] the same runs' wall time over the time spent in library kernels
(renders, ray casts, registrations, OpenCV, clustering, contact queries; from a profile of the
same scenario). [3], [6] sweep throughput of make sweep's and make sweep-sensors' plans on 1 and 2
Dask workers, the scaling, and the projected time of 1,000 trials. Then where the time goes.
"""

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_lidar  # noqa: E402
import bench_localization  # noqa: E402
import bench_stereo  # noqa: E402

from lbdrake.paths import DIAGRAMS_DIR  # noqa: E402
from lbdrake.scenario import load_scenario  # noqa: E402
from lbdrake.sim.runner import simulate  # noqa: E402

FILE = DIAGRAMS_DIR / "blind_corner.yaml"
# Full fidelity: SGBM stereo, the 640 x 480 pole camera at 30 fps, lidar, EKF, 1 ms plant.
FULL = ("policy: connected",)
# Fast mode: stereo depth + noise law, the pole camera at 15 fps rendering only where a body
# moves, 4 ms plant and actuator step.
# (At 320 x 240 the far RC car shrinks below the detector's 3 x 3 opening and the connected
# rover brakes too late.)
FAST = (
    "policy: connected",
    "ego.stereo.mode: fast",
    "infrastructure_camera.rate_hz: 15.0",
    "infrastructure_camera.render: changed_region",
    "simulation.plant_time_step_s: 0.004",
)
# The labelled reference: ground-truth visibility filter instead of sensors, truth localization.
ORACLE = ("policy: connected", "perception_source: oracle", "localization: ground_truth")
# make sweep's trials: the oracle reference with the 4 ms dynamics, run until through the junction.
SWEEP_SETS = (
    "perception_source: oracle",
    "localization: ground_truth",
    "simulation: {duration_s: 8.0, end_when_junction_cleared: true, plant_time_step_s: 0.004}",
)
# make sweep-sensors' trials: the same plan on the sensor stack in fast sensor mode.
SENSOR_SWEEP_SETS = (
    "ego.stereo.mode: fast",
    "infrastructure_camera.rate_hz: 15.0",
    "infrastructure_camera.render: changed_region",
    "simulation: {duration_s: 8.0, end_when_junction_cleared: true, plant_time_step_s: 0.004}",
)
SWEEP_VARY = (
    "policy=choice(onboard, onboard_cautious, connected, connected_cautious)",
    "agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)",
    "agents[0].start_s_m=uniform(-6.0, -3.0)",
    "ego.start_s_m=uniform(-1.5, -0.3)",
    "friction_mu=uniform(0.5, 0.85)",
    "v2i.latency_s=uniform(0.0, 0.5)",
    "v2i.loss=uniform(0.0, 0.5)",
)


def closed_loop(overrides, duration=4.0):
    s = load_scenario(FILE, "condition_3", list(overrides) + [f"simulation.duration_s: {duration}"])
    t0 = time.perf_counter()
    o = simulate(s, name="condition_3").outcome
    total = time.perf_counter() - t0
    return o.sim_time_s / o.wall_time_s, o.sim_time_s, o.wall_time_s, total - o.wall_time_s


# The library kernels of goal 2 (issue 15): renders, ray casts, registrations, SGBM and the other
# OpenCV image operations, clustering, contact queries. A port Eval asked by the stereo camera is
# its RgbdSensor render.
KERNEL_NAMES = (
    "RenderColorImage",
    "RenderDepthImage",
    "RenderLabelImage",
    "ComputePointPairPenetration",
    "ComputeSignedDistancePairwiseClosestPoints",
    "ComputeSignedDistanceToPoint",
    "HasCollisions",
)


def _is_kernel(func: str) -> bool:
    return "open3d" in func or "cv2" in func or any(k in func for k in KERNEL_NAMES)


def profile(overrides, duration=3.0):
    """Share of the simulation's time per lbdrake module (own time), plus Drake/other; and the
    seconds spent in library kernels (KERNEL_NAMES, Open3D, OpenCV, the stereo renders)."""
    s = load_scenario(FILE, "condition_3", list(overrides) + [f"simulation.duration_s: {duration}"])
    prof = cProfile.Profile()
    prof.enable()
    simulate(s, name="condition_3")
    prof.disable()
    stats = pstats.Stats(prof)
    by = defaultdict(float)
    total = kernels = 0.0

    def module(file):
        return file.split("/lbdrake/")[-1] if "/lbdrake/" in file else "other"

    for (file, _, func), (_, _, tottime, _, callers) in stats.stats.items():
        total += tottime
        kernels += tottime if _is_kernel(func) else 0.0
        if func.endswith(".Eval>") or func == "<built-in method pydrake.systems.framework.Eval>":
            kernels += sum(
                ctt for (cfile, _, _), (_, _, ctt, _) in callers.items() if cfile.endswith("stereo_camera.py")
            )
        if "/lbdrake/" in file:
            by[module(file)] += tottime
        elif "open3d" in file or "open3d" in func:
            by["open3d"] += tottime
        elif "cv2" in func or "cv2" in file:
            by["opencv"] += tottime
        elif "pydrake" not in file and "pydrake" not in func and file == "~":
            by["numpy" if "numpy" in func or "ndarray" in func else "python built-ins"] += tottime
        elif "pydrake" in file or "pydrake" in func:
            name = func.rstrip(">").split(".")[-1]
            if name == "Eval":
                # A port evaluation runs whatever computes that port in C++ (a camera's render,
                # the plant's kinematics): charge it to the block that asked.
                for (cfile, _, _), (_, _, ctt, _) in callers.items():
                    by[f"drake port Eval from {module(cfile)} (renders, queries)"] += ctt
            elif name == "AdvanceTo":
                by["drake AdvanceTo (plant steps, events, calls into Python)"] += tottime
            else:
                by[f"drake {name}"] += tottime
        else:
            by["other python"] += tottime
    return sorted(((k, v / total) for k, v in by.items()), key=lambda kv: -kv[1])[:12], total, kernels


def sweep_rate(workers, trials, sets=SWEEP_SETS):
    """make sweep's trials per second on a local cluster: end to end (cluster start and the
    workers' first imports included), and while running (trials / the busiest worker's time in
    trials)."""
    from lbdrake.evaluation.sweep import TIMING, SweepPlan, parse_vary, read_rows, sweep

    plan = SweepPlan(str(FILE), "condition_3", sets, parse_vary(list(SWEEP_VARY)), trials, 0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sweep(plan, Path(d), workers=workers, progress=False, log=lambda m: None)
        end_to_end = trials / (time.perf_counter() - t0)
        _, timing = read_rows(Path(d) / TIMING)
    busy = defaultdict(float)
    for t in timing:
        busy[t["worker"]] += float(t["trial_wall_s"])
    return end_to_end, trials / max(busy.values())


def matcher_in_the_loop(duration=30.0):
    """The car-park drive on the EKF: median registration time per scan and horizontal RMSE."""
    from lbdrake.estimation.accuracy import errors
    from lbdrake.estimation.scan_matcher import MatcherDiagnostics

    s = load_scenario(DIAGRAMS_DIR / "parking_garage.yaml", "garage_drive", [f"simulation.duration_s: {duration}"])
    r = simulate(s, name="garage_drive")
    _, _, _, e = errors(r.series)
    ms = MatcherDiagnostics(r.series["scan_match_diagnostics"][1]).compute_ms
    per_scan = ms[np.r_[True, np.diff(ms) != 0] & (ms > 0)]  # the log holds each value until the next scan
    return float(np.median(per_scan)), float(np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)))


def _met(ok: bool) -> str:
    return "met" if ok else "NOT MET"


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--sweep-trials", type=int, default=100)
    ap.add_argument("--sensor-sweep-trials", type=int, default=10, help="per worker")
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--profile-only", action="store_true", help="only the closed-loop profiles")
    args = ap.parse_args()
    if args.profile_only:
        return print_profiles()
    rows = kernel_rows(args.repeat) + closed_loop_rows()
    if not args.skip_sweep:
        rows += sweep_rows(args.sweep_trials, args.sensor_sweep_trials)
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))
    print()
    print_profiles()


def kernel_rows(repeat):
    """Goal 5: lidar, stereo and scan matcher against their baselines."""
    rows = []
    # Both sides on all cores (the closed loop's default), then on one (a sweep worker's).
    for threads, label in ((0, "all cores"), (1, "one thread, as a sweep worker")):
        ((_, slices, n, bare, ours, ratio, cast, model),) = bench_lidar.run("VLP-16", repeat, (36,), threads)
        rows.append(
            (
                f"[5] lidar VLP-16 scan (36 slices, 28,800 rays), {label}",
                f"{ours:.2f} ms",
                f"bare cast_rays {bare:.2f} ms",
                f"{ratio:.2f}x throughput",
                f">= 0.7x: {_met(ratio >= 0.7)}",
            )
        )
    st = bench_stereo.measure(repeat)
    share = st["full"] * st["rate_hz"] / 10
    rows.append(
        (
            "[5] stereo frame, full (render pair + SGBM)",
            f"{st['full']:.1f} ms",
            f"render pair {st['render_pair']:.1f} ms",
            f"{share:.0f} % of real time at {st['rate_hz']:g} Hz",
            f"<= 40 %: {_met(share <= 40)}",
        )
    )
    rows.append(
        (
            "    stereo frame, fast (depth at the output pixels + noise law)",
            f"{st['fast']:.1f} ms",
            f"its depth render {st['render_depth']:.1f} ms; the whole image's {st['render_whole_depth']:.1f} ms",
            f"{st['fast'] * st['rate_hz'] / 10:.0f} % of real time",
            "",
        )
    )
    median_ms, rmse = matcher_in_the_loop()
    rows.append(
        (
            "[5] scan matcher ndt_icp in the loop (car park, 30 s)",
            f"{median_ms:.1f} ms median",
            f"horizontal RMSE {100 * rmse:.2f} cm",
            "",
            f"<= 15 ms and <= 1 cm: {_met(median_ms <= 15 and rmse <= 0.01)}",
        )
    )
    scans = bench_localization._scans(3)
    for method, (b, o) in bench_localization.measure_matchers(scans, ("ndt", "ndt_icp"), max(3, repeat // 4)).items():
        rows.append(
            (
                f"    scan matcher {method}, cold (0.11 m guess)",
                f"{o:.1f} ms",
                f"bare Open3D {b:.1f} ms",
                f"{o / b:.2f}x time",
                "",
            )
        )
    prop, upd = bench_localization.measure_ekf(scans[0][4])
    rows.append(
        (
            "    EKF step (200 Hz)",
            f"{1e3 * prop:.0f} us",
            f"with scan update {1e3 * upd:.0f} us",
            f"{prop * 200 / 10:.1f} % of a core",
            "",
        )
    )
    return rows


def closed_loop_rows():
    """Goal 1 (real-time factor) and goal 2 (wall time over the kernels' time, same scenario)."""
    rows = []
    for name, ov, goal in (
        ("full fidelity", FULL, 1.0),
        ("fast sensor mode", FAST, 2.0),
        ("oracle reference", ORACLE, None),
        ("oracle reference, 4 ms dynamics", ORACLE + ("simulation.plant_time_step_s: 0.004",), None),
    ):
        r, sim_t, wall, build = closed_loop(ov)
        rows.append(
            (
                f"[1] closed loop condition 3 connected, {name}" if goal else f"    closed loop, {name}",
                f"{r:.2f}x real time",
                f"{sim_t:.1f} s simulated in {wall:.1f} s",
                f"build + calibration {build:.1f} s",
                f">= {goal:g}x: {_met(r >= goal)}" if goal else "",
            )
        )
        if goal:
            _, profiled, kernels = profile(ov, duration=sim_t)
            over = wall / max(kernels, 1e-9)
            rows.append(
                (
                    f"[2] {name}: wall / library kernels",
                    f"{over:.2f}x",
                    f"kernels {kernels:.1f} s of {wall:.1f} s wall",
                    f"Python and framework {100 * (1 - kernels / wall):.0f} %",
                    f"<= 1.25x: {_met(over <= 1.25)}",
                )
            )
    return rows


def sweep_rows(trials, sensor_trials):
    """Goals 3 and 6: the sweep plans' throughput and scaling from 1 to 2 workers."""
    rows = []
    for label, sets, n, budget in (
        ("oracle reference", SWEEP_SETS, trials, 10.0),
        ("sensor stack, fast mode", SENSOR_SWEEP_SETS, sensor_trials, 60.0),
    ):
        (e1, r1), (e2, r2) = sweep_rate(1, n, sets), sweep_rate(2, 2 * n, sets)
        rows.append(
            (f"    sweep {label}, 1 worker ({n} trials)", f"{r1:.3f} trials/s running", f"{e1:.3f} end to end", "", "")
        )
        scaling = r2 / (2 * r1)
        rows.append(
            (
                f"[6] sweep {label}, 2 workers ({2 * n} trials)",
                f"{r2:.3f} trials/s running",
                f"{e2:.3f} end to end",
                f"scaling {100 * scaling:.0f} % running, {100 * e2 / (2 * e1):.0f} % end to end",
                f">= 85 %: {_met(scaling >= 0.85)}" if "sensor" in label else "",
            )
        )
        minutes = 1000 / r2 / 60
        rows.append(
            (
                "[3]   -> 1,000 trials at 2 workers",
                f"{minutes:.1f} min projected",
                "",
                "",
                f"<= {budget:g} min: {_met(minutes <= budget)}",
            )
        )
    return rows


def print_profiles():
    for name, ov in (("full fidelity", FULL), ("fast mode", FAST)):
        shares, total, _ = profile(ov)
        print(f"where the {name} time goes (cProfile own time, {total:.1f} s for 3 s simulated):")
        for k, v in shares:
            print(f"  {100 * v:5.1f} %  {k}")


if __name__ == "__main__":
    main()
