"""``lbdrake eval-localization``: runs a scenario per scan-matching method and writes the error
statistics, TUM trajectories (no alignment is needed: the map fixes the frame) and plots. The
statistics themselves are in ``lbdrake/estimation/accuracy.py`` (re-exported here)."""

import json
from pathlib import Path

import numpy as np

from lbdrake.estimation.accuracy import AXES, AxisStats, LocalizationStats, errors, stats, write_tum
from lbdrake.estimation.ekf import EkfInnovation
from lbdrake.estimation.scan_matcher import MatcherDiagnostics

__all__ = [
    "AXES",
    "AxisStats",
    "LocalizationStats",
    "errors",
    "evaluate",
    "format_table",
    "outage_mask",
    "plot",
    "stats",
    "write_tum",
]


def plot(out: Path, label: str, t, est, truth, e, zones=()) -> list[Path]:
    from lbdrake.viz.plot_style import pyplot

    plt = pyplot()
    paths = []
    fig, ax = plt.subplots(figsize=(8, 5))
    for z in zones:
        x0, y0, x1, y1 = z.box
        ax.add_patch(
            plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color="0.85", zorder=0, label=f"GNSS {z.mode}: {z.name}")
        )
    ax.plot(truth[0], truth[1], "k-", lw=2, label="truth")
    ax.plot(est[0], est[1], "r--", lw=1.2, label=f"estimate ({label})")
    ax.set_aspect("equal")
    ax.set_xlabel("east x [m]")
    ax.set_ylabel("north y [m]")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(f"path: truth vs estimate, {label}")
    p = out / "path.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    fig, axs = plt.subplots(4, 1, figsize=(8, 7), sharex=True)
    for i, name in enumerate(("east [m]", "north [m]", "up [m]", "heading [deg]")):
        axs[i].plot(t, e[:, i], lw=1)
        axs[i].axhline(0, color="k", lw=0.5)
        axs[i].set_ylabel(name)
    axs[-1].set_xlabel("time [s]")
    axs[0].set_title(f"estimate - truth, {label}")
    p = out / "error.png"
    fig.tight_layout()
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths


def outage_mask(truth: np.ndarray, zones) -> np.ndarray:
    m = np.zeros(truth.shape[1], bool)
    for z in zones:
        if z.mode == "outage":
            m |= np.array([z.contains(x, y) for x, y in zip(truth[0], truth[1])])
    return m


def format_table(rows: list[LocalizationStats]) -> str:
    head = f"{'run':<28} {'axis':<8} {'ME':>8} {'MAE':>8} {'MSE':>9} {'SD':>8} {'RMSE':>8} {'max':>8}"
    lines = [head, "-" * len(head)]
    for r in rows:
        for a in AXES:
            s = r.axes[a]
            lines.append(
                f"{r.label:<28} {a:<8} {s.ME:8.4f} {s.MAE:8.4f} {s.MSE:9.5f} {s.SD:8.4f} {s.RMSE:8.4f} {s.max_abs:8.4f}"
            )
        h = r.heading
        lines.append(
            f"{r.label:<28} {'yaw deg':<8} {h.ME:8.4f} {h.MAE:8.4f} {h.MSE:9.5f} {h.SD:8.4f} {h.RMSE:8.4f} {h.max_abs:8.4f}"
        )
    return "\n".join(lines)


def evaluate(file, scenario_name: str, matchers: list[str], overrides, out: Path) -> list[LocalizationStats]:
    """Runs the scenario once per matcher ('none' = INS/GNSS without scan matching) and writes,
    per run, truth.tum, estimate.tum, path.png, error.png and stats.json under out/<matcher>/."""
    from lbdrake.scenario import load_scenario
    from lbdrake.sim.runner import simulate

    rows = []
    for m in matchers:
        extra = ["ekf.use_scan_matching: false"] if m == "none" else [f"scan_matcher.method: {m}"]
        s = load_scenario(file, scenario_name, list(overrides) + extra)
        if s.localization == "ground_truth":
            s = load_scenario(file, scenario_name, list(overrides) + extra + ["localization: ekf_passive"])
        result = simulate(s, name=scenario_name)
        t, est, truth, e = errors(result.series)
        d = out / m
        d.mkdir(parents=True, exist_ok=True)
        write_tum(d / "truth.tum", t, truth)
        write_tum(d / "estimate.tum", t, est)
        zones = s.gnss.zones if s.gnss.enabled else []
        plot(d, "INS/GNSS" if m == "none" else m, t, est, truth, e, zones)
        label = "INS/GNSS" if m == "none" else m
        run = [stats(f"{label} all", e)]
        mask = outage_mask(truth, zones) if zones else None
        if mask is not None and mask.any():
            run.append(stats(f"{label} GNSS outage", e, mask))
        inn = EkfInnovation(result.series["ekf_innovation"][1])
        diag = MatcherDiagnostics(result.series["scan_match_diagnostics"][1])
        ms = diag.compute_ms
        extra_info = {
            "scan_accepted": float(inn.scan_accepted[-1]),
            "scan_gated_by_ekf": float(inn.scan_gated[-1]),
            "matcher_rejected": float(diag.rejected_count[-1]),
            "matcher_median_ms": float(np.median(ms[ms > 0])) if np.any(ms > 0) else None,
            "gnss_accepted": float(inn.gnss_accepted[-1]),
            "gnss_gated": float(inn.gnss_gated[-1]),
            "collision": result.outcome.collision,
            "sim_time_s": result.outcome.sim_time_s,
        }
        (d / "stats.json").write_text(json.dumps({"runs": [r.to_json() for r in run], **extra_info}, indent=2) + "\n")
        rows.extend(run)
    return rows
