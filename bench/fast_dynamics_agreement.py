"""Does make sweep's 4 ms dynamics change the outcomes? Paired trials at 1 ms and at 4 ms.

    .venv/bin/python bench/fast_dynamics_agreement.py [--trials 80] [--workers 2]

Runs the first N trials of make sweep's plan (same sampled values, same seeds) once with the
default 1 ms plant and actuator step and once with 4 ms, and prints how many trials end the
same way (collision, stopped, end reason), the differences in minimum gap and collision speed,
and both throughputs.
"""

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from run_all import FILE, SWEEP_SETS, SWEEP_VARY  # noqa: E402

from lbdrake.evaluation.sweep import SweepPlan, parse_vary, sweep  # noqa: E402


def run(time_step: float, trials: int, workers: int, out: Path) -> tuple[list[dict], float]:
    sets = tuple(s.replace("plant_time_step_s: 0.004", f"plant_time_step_s: {time_step}") for s in SWEEP_SETS)
    plan = SweepPlan(str(FILE), "condition_3", sets, parse_vary(list(SWEEP_VARY)), trials, 0)
    t0 = time.perf_counter()
    results = sweep(plan, out, workers=workers, progress=False, log=lambda m: None)
    rate = trials / (time.perf_counter() - t0)
    with open(results, newline="") as f:
        return list(csv.DictReader(f)), rate


def _float(v):
    return float(v) if v not in ("", None) else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=80)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        ref, rate_ref = run(0.001, args.trials, args.workers, Path(d) / "1ms")
        fast, rate_fast = run(0.004, args.trials, args.workers, Path(d) / "4ms")
    same = [
        (a["collision"], a["stopped"], a["end_reason"]) == (b["collision"], b["stopped"], b["end_reason"])
        for a, b in zip(ref, fast)
    ]
    gap = np.array([abs(_float(a["min_gap_m"]) - _float(b["min_gap_m"])) for a, b in zip(ref, fast)])
    gap = gap[np.isfinite(gap)]
    hit = np.array(
        [
            abs(_float(a["collision_speed_mps"]) - _float(b["collision_speed_mps"]))
            for a, b in zip(ref, fast)
            if a["collision"].lower() == b["collision"].lower() == "true"
        ]
    )
    print(f"{sum(same)}/{len(same)} trials end the same way (collision, stopped, end reason)")
    print(
        f"min gap |1 ms - 4 ms|: median {1e3 * np.median(gap):.1f} mm, 90 % {1e3 * np.quantile(gap, 0.9):.1f} mm, "
        f"max {1e3 * gap.max():.1f} mm"
    )
    if len(hit):
        print(f"collision speed |1 ms - 4 ms| over {len(hit)} collisions: max {hit.max():.3f} m/s")
    print(f"throughput: 1 ms {rate_ref:.2f} trials/s, 4 ms {rate_fast:.2f} trials/s ({rate_fast / rate_ref:.2f}x)")
    for a, b, ok in zip(ref, fast, same):
        if not ok:
            print(f"  trial {a['trial']} ({a['vary:policy']}): 1 ms {a['end_reason']}, 4 ms {b['end_reason']}")


if __name__ == "__main__":
    main()
