"""The benchmark table: every cost next to its baseline, measured in the same run.

    .venv/bin/python bench/run_all.py [--repeat N] [--sweep-trials N] [--skip-sweep] [--profile-only]

Rows: lidar throughput vs one bare Open3D cast_rays call on the same rays; scan matcher vs the
bare Open3D registration calls; stereo frame cost (full SGBM and fast); EKF step; closed-loop
real-time factor of the blind corner in full fidelity, in fast mode and on the oracle reference,
with a profile of where the fast mode's time goes; sweep throughput on 1 and 2 Dask workers.
"""

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import bench_lidar          # noqa: E402
import bench_localization   # noqa: E402
import bench_stereo         # noqa: E402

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
FAST = ("policy: connected", "ego.stereo.mode: fast", "infrastructure_camera.rate_hz: 15.0",
        "infrastructure_camera.render: changed_region",
        "simulation.plant_time_step_s: 0.004")
# The labelled reference: ground-truth visibility filter instead of sensors, truth localization.
ORACLE = ("policy: connected", "perception_source: oracle", "localization: ground_truth")
# make sweep's trials: the oracle reference with the 4 ms dynamics, run until through the junction.
SWEEP_SETS = ("perception_source: oracle", "localization: ground_truth",
              "simulation: {duration_s: 8.0, end_when_junction_cleared: true, plant_time_step_s: 0.004}")
SWEEP_VARY = ("policy=choice(onboard, onboard_cautious, connected, connected_cautious)",
              "agents[0].speed_mps=normal(2.975, 0.681, 1.5, 4.5)", "agents[0].start_s_m=uniform(-6.0, -3.0)",
              "ego.start_s_m=uniform(-1.5, -0.3)", "friction_mu=uniform(0.5, 0.85)",
              "v2i.latency_s=uniform(0.0, 0.5)", "v2i.loss=uniform(0.0, 0.5)")


def closed_loop(overrides, duration=4.0):
    s = load_scenario(FILE, "condition_3", list(overrides) + [f"simulation.duration_s: {duration}"])
    t0 = time.perf_counter()
    o = simulate(s, name="condition_3").outcome
    total = time.perf_counter() - t0
    return o.sim_time_s / o.wall_time_s, o.sim_time_s, o.wall_time_s, total - o.wall_time_s


def profile(overrides, duration=3.0):
    """Share of the simulation's time per lbdrake module (own time), plus Drake/other."""
    s = load_scenario(FILE, "condition_3", list(overrides) + [f"simulation.duration_s: {duration}"])
    prof = cProfile.Profile()
    prof.enable()
    simulate(s, name="condition_3")
    prof.disable()
    stats = pstats.Stats(prof)
    by = defaultdict(float)
    total = 0.0

    def module(file):
        return file.split("/lbdrake/")[-1] if "/lbdrake/" in file else "other"

    for (file, _, func), (_, _, tottime, _, callers) in stats.stats.items():
        total += tottime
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
    return sorted(((k, v / total) for k, v in by.items()), key=lambda kv: -kv[1])[:12], total


def sweep_rate(workers, trials):
    """make sweep's trials per second on a local cluster: end to end (cluster start and the
    workers' first imports included), and while running (trials / the busiest worker's time in
    trials)."""
    from lbdrake.evaluation.sweep import TIMING, SweepPlan, parse_vary, read_rows, sweep
    plan = SweepPlan(str(FILE), "condition_3", SWEEP_SETS, parse_vary(list(SWEEP_VARY)), trials, 0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        sweep(plan, Path(d), workers=workers, progress=False, log=lambda m: None)
        end_to_end = trials / (time.perf_counter() - t0)
        _, timing = read_rows(Path(d) / TIMING)
    busy = defaultdict(float)
    for t in timing:
        busy[t["worker"]] += float(t["trial_wall_s"])
    return end_to_end, trials / max(busy.values())


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--sweep-trials", type=int, default=100)
    ap.add_argument("--skip-sweep", action="store_true")
    ap.add_argument("--profile-only", action="store_true", help="only the closed-loop profiles")
    args = ap.parse_args()
    if args.profile_only:
        return print_profiles()
    rows = []

    (_, slices, n, bare, ours, ratio, cast, model), = bench_lidar.run("VLP-16", args.repeat, (36,))
    rows.append(("lidar VLP-16 scan (36 slices, 28,800 rays)", f"{ours:.2f} ms", f"bare cast_rays {bare:.2f} ms",
                 f"{ratio:.2f}x throughput", "goal >= 0.7x"))
    scans = bench_localization._scans(3)
    for method, (b, o) in bench_localization.measure_matchers(scans, ("ndt", "ndt_icp"), max(3, args.repeat // 4)).items():
        rows.append((f"scan matcher {method} (car park, 0.11 m guess)", f"{o:.1f} ms", f"bare Open3D {b:.1f} ms",
                     f"{o / b:.2f}x time", "goal <= 25 ms, overhead <= 10 %"))
    st = bench_stereo.measure(args.repeat)
    rows.append(("stereo frame, full (render pair + SGBM)", f"{st['full']:.1f} ms", f"render pair {st['render_pair']:.1f} ms",
                 f"{st['full'] * st['rate_hz'] / 10:.0f} % of real time at {st['rate_hz']:g} Hz", "goal <= 40 %"))
    rows.append(("stereo frame, fast (depth + noise law)", f"{st['fast']:.1f} ms", f"render depth {st['render_depth']:.1f} ms",
                 f"{st['fast'] * st['rate_hz'] / 10:.0f} % of real time", ""))
    prop, upd = bench_localization.measure_ekf(scans[0][4])
    rows.append(("EKF step (200 Hz)", f"{1e3 * prop:.0f} us", f"with scan update {1e3 * upd:.0f} us",
                 f"{prop * 200 / 10:.1f} % of a core", ""))
    rtf = {}
    for name, ov in (("full fidelity", FULL), ("fast mode", FAST), ("oracle reference", ORACLE),
                     ("oracle reference, 4 ms dynamics", ORACLE + ("simulation.plant_time_step_s: 0.004",))):
        r, sim_t, wall, build = closed_loop(ov)
        rtf[name] = r
        goal = {"full fidelity": "goal >= 2x", "fast mode": "goal >= 30x"}.get(name, "")
        rows.append((f"closed loop condition 3 connected, {name}", f"{r:.2f}x real time",
                     f"{sim_t:.1f} s simulated in {wall:.1f} s", f"build + calibration {build:.1f} s", goal))
    if not args.skip_sweep:
        (e1, r1), (e2, r2) = sweep_rate(1, args.sweep_trials), sweep_rate(2, args.sweep_trials)
        n = args.sweep_trials
        rows.append((f"sweep, make sweep's trials, 1 worker ({n} trials)", f"{r1:.2f} trials/s running",
                     f"{e1:.2f} trials/s end to end", "", ""))
        rows.append((f"sweep, make sweep's trials, 2 workers ({n} trials)", f"{r2:.2f} trials/s running",
                     f"{e2:.2f} trials/s end to end", f"scaling {100 * r2 / (2 * r1):.0f} % running, "
                     f"{100 * e2 / (2 * e1):.0f} % end to end", "goal >= 80 %"))
        rows.append(("  -> 1,000 trials at 2 workers", f"{1000 / r2 / 60:.1f} min", "", "", "goal <= 10 min"))
    w = [max(len(r[i]) for r in rows) for i in range(5)]
    for r in rows:
        print("  ".join(c.ljust(w[i]) for i, c in enumerate(r)))
    print()
    print_profiles()


def print_profiles():
    for name, ov in (("full fidelity", FULL), ("fast mode", FAST)):
        shares, total = profile(ov)
        print(f"where the {name} time goes (cProfile own time, {total:.1f} s for 3 s simulated):")
        for k, v in shares:
            print(f"  {100 * v:5.1f} %  {k}")

if __name__ == "__main__":
    main()
