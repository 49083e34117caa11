"""``lbdrake report DIR``: plots and an HTML page for a sweep folder (results.csv + sweep.json).

Outcome maps (collision, junction-cleared or stopped rate over two varied keys, one panel per
policy; by default the collision rate over the first two numeric ones),
distributions of minimum gap, response time and braking distance, localization errors, a
summary table per policy, the errors, and the sweep's settings and versions.

The report counts only the rows of results.csv that hold a trial of the sweep's plan (checked
as on ``--resume``: ``sweep.checked_results``); the others are listed with their line numbers,
one line each on stderr too. It reads results.csv and never writes it: what it derives goes to
files of its own in the folder."""

from __future__ import annotations

import html
import json
import math
import sys
from pathlib import Path

import numpy as np

from lbdrake.errors import ScenarioError
from lbdrake.evaluation.sweep import checked_results
from lbdrake.evaluation.trials import RESULTS, TIMING, read_rows


def _num(v):
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _flag(v) -> bool:
    return str(v).lower() == "true"


def _policy(r: dict) -> str:
    return r.get("vary:policy") or r.get("policy") or "-"


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a rate of ``k`` in ``n`` (95 % with z = 1.96). Its end at 0
    (k = 0) and at 1 (k = n) are exact: the formula's difference of two equal terms leaves a
    rounding residue there (1.7e-18 for 0 in 238), which would put a rate of exactly 0 outside
    an interval starting at 0."""
    if n <= 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (0.0 if k <= 0 else max(0.0, centre - half)), (1.0 if k >= n else min(1.0, centre + half))


def summarize(rows: list[dict]) -> list[dict]:
    out = []
    for policy in sorted({_policy(r) for r in rows}):
        rs = [r for r in rows if _policy(r) == policy]
        ok = [r for r in rs if r["status"] == "ok"]
        coll = [r for r in ok if _flag(r["collision"])]
        gaps = [g for g in (_num(r["min_gap_m"]) for r in ok) if g is not None]
        resp = [g for g in (_num(r["response_time_s"]) for r in ok) if g is not None]
        clear = [g for g in (_num(r.get("junction_clear_s")) for r in ok) if g is not None]
        n = max(len(ok), 1)
        p = len(coll) / n
        ci_lo, ci_hi = wilson_interval(len(coll), n)  # of the collision rate
        out.append(
            dict(
                policy=policy,
                trials=len(rs),
                errors=len(rs) - len(ok),
                collisions=len(coll),
                collision_rate=p,
                ci_lo=ci_lo,
                ci_hi=ci_hi,
                stopped=sum(_flag(r["stopped"]) for r in ok),
                min_gap_median_m=float(np.median(gaps)) if gaps else None,
                response_median_s=float(np.median(resp)) if resp else None,
                junction_clear_median_s=float(np.median(clear)) if clear else None,
                junction_cleared=len(clear),
            )
        )
    return out


def _numeric_vary_keys(rows: list[dict]) -> list[str]:
    keys = []
    for k in rows[0]:
        if k.startswith("vary:") and k != "vary:policy":
            vals = [_num(r[k]) for r in rows]
            if all(v is not None for v in vals) and len(set(vals)) > 1:
                keys.append(k)
    return keys


# Rates an outcome map can show: name -> (label, does this trial count).
MAP_METRICS = {
    "collision": ("collision rate", lambda r: _flag(r["collision"])),
    "cleared": ("junction-cleared rate", lambda r: _num(r.get("junction_clear_s")) is not None),
    "stopped": ("stopped rate", lambda r: _flag(r["stopped"])),
}


def parse_map(text: str) -> tuple[str, str, str]:
    """'KEY_X,KEY_Y[,METRIC]' -> (KEY_X, KEY_Y, METRIC); keys as given to --vary."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3) or not all(parts):
        raise ScenarioError(f"--map '{text}': expected 'KEY_X,KEY_Y[,{'|'.join(MAP_METRICS)}]'")
    metric = parts[2] if len(parts) == 3 else "collision"
    if metric not in MAP_METRICS:
        raise ScenarioError(f"--map '{text}': unknown rate '{metric}' (one of {', '.join(MAP_METRICS)})")
    return parts[0], parts[1], metric


def check_map_keys(maps, keys: list[str], what: str = "a --vary key of this sweep") -> None:
    """Every key of the (key_x, key_y, metric) maps is one of ``keys``; else a ScenarioError."""
    for kx, ky, _ in maps:
        for key in (kx, ky):
            if key not in keys:
                raise ScenarioError(f"--map: '{key}' is not {what} ({', '.join(keys) or 'none'})")


def map_rates(rs: list[dict], kx: str, ky: str, metric: str, bins: int = 8):
    """The outcome map's cells: x and y bin edges and the rate per cell (x, y), masked where no
    trial fell."""
    counts = MAP_METRICS[metric][1]
    hit = np.array([counts(r) for r in rs], float)
    x = np.array([_num(r[f"vary:{kx}"]) for r in rs])
    y = np.array([_num(r[f"vary:{ky}"]) for r in rs])
    bx = np.linspace(x.min(), x.max() + 1e-9, bins + 1)
    by = np.linspace(y.min(), y.max() + 1e-9, bins + 1)
    n, _, _ = np.histogram2d(x, y, [bx, by])
    c, _, _ = np.histogram2d(x, y, [bx, by], weights=hit)
    return bx, by, np.ma.masked_where(n == 0, c / np.maximum(n, 1))


def _draw_map(fig, ax, rs: list[dict], kx: str | None, ky: str | None, metric: str) -> None:
    label, counts = MAP_METRICS[metric]
    if kx and ky and rs:
        bx, by, rate = map_rates(rs, kx, ky, metric)
        import matplotlib.pyplot as plt

        # Grey: no trial fell in the cell.
        cmap = plt.get_cmap("Reds" if metric == "collision" else "Greens").with_extremes(bad="#d0d0d0")
        im = ax.pcolormesh(bx, by, rate.T, vmin=0, vmax=1, cmap=cmap, shading="flat")
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        fig.colorbar(im, ax=ax, label=label)
        return
    hit = np.array([counts(r) for r in rs], float)
    if kx and rs:
        x = np.array([_num(r[f"vary:{kx}"]) for r in rs])
        bx = np.linspace(x.min(), x.max() + 1e-9, 11)
        idx = np.clip(np.digitize(x, bx) - 1, 0, len(bx) - 2)
        rate = [hit[idx == i].mean() if np.any(idx == i) else np.nan for i in range(len(bx) - 1)]
        ax.step(bx[:-1], rate, where="post")
        ax.set_ylim(-0.05, 1.05)
        ax.set_xlabel(kx)
        ax.set_ylabel(label)
    else:
        ax.bar([metric, "not"], [hit.sum(), len(hit) - hit.sum()])


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def write_report(folder: Path, maps=(), log=_warn) -> list[Path]:
    """Writes the report into ``folder``. ``maps``: (key_x, key_y, metric) outcome maps; by default
    the collision rate over the first two numeric varied keys. The first map is outcome_map.png,
    further ones outcome_map_2.png, ... ``log``: one line per row of results.csv not counted."""
    from lbdrake.viz.plot_style import pyplot

    pyplot()  # the Agg backend and lbdrake's one plotting style

    folder = Path(folder)
    results = folder / RESULTS
    if not results.exists():
        raise ScenarioError(f"report: {folder} holds no sweep ({RESULTS} is missing)")
    rows, bad, settings = checked_results(folder)
    for b in bad:
        log(f"{b}: not counted")
    _, timing = read_rows(folder / TIMING)
    ok = [r for r in rows if r["status"] == "ok"]
    policies = sorted({_policy(r) for r in ok}) or ["-"]
    written = _write_maps(folder, ok, policies, maps)
    written.append(_write_distributions(folder, ok, policies))
    written += _write_localization(folder, ok)
    summary = summarize(rows)
    not_counted = [str(b) for b in bad]
    (folder / "summary.json").write_text(
        json.dumps(dict(summary=summary, settings=settings, not_counted=not_counted), indent=1) + "\n"
    )
    written.append(folder / "summary.json")
    p = folder / "report.html"
    p.write_text(_page(rows, summary, settings, timing, [q for q in written if q.suffix == ".png"], not_counted))
    written.append(p)
    return written


def _write_maps(folder: Path, ok: list[dict], policies: list[str], maps) -> list[Path]:
    """The outcome maps, one panel per policy."""
    import matplotlib.pyplot as plt

    numeric = [k[5:] for k in _numeric_vary_keys(ok)] if ok else []
    check_map_keys(maps, numeric, "a numeric --vary key of this sweep")
    maps = list(maps) or [(*(numeric + [None, None])[:2], "collision")]
    written = []
    for m, (kx, ky, metric) in enumerate(maps):
        fig, axes = plt.subplots(1, len(policies), figsize=(4.8 * len(policies), 4.0), squeeze=False)
        for ax, policy in zip(axes[0], policies):
            rs = [r for r in ok if _policy(r) == policy]
            _draw_map(fig, ax, rs, kx, ky, metric)
            ax.set_title(f"policy {policy} ({len(rs)} trials)")
        fig.tight_layout()
        p = folder / ("outcome_map.png" if m == 0 else f"outcome_map_{m + 1}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        written.append(p)
    return written


def _bin_edges(values: list[float], bins: int = 30) -> np.ndarray:
    """Edges shared by every policy's histogram of a metric. Values that (nearly) coincide, as a
    small sweep's can, get a bin width of their own scale: matplotlib refuses 30 bins over a
    range of a few ulps ("Too many bins for data range")."""
    if not values:
        return np.linspace(0.0, 1.0, bins + 1)
    lo, hi = min(values), max(values)
    if hi - lo < 1e-6 * max(1.0, abs(lo), abs(hi)):
        half = 0.05 * max(1.0, abs(lo))
        lo, hi = lo - half, hi + half
    return np.linspace(lo, hi, bins + 1)


def _write_distributions(folder: Path, ok: list[dict], policies: list[str]) -> Path:
    import matplotlib.pyplot as plt

    metrics = [
        ("min_gap_m", "minimum gap to an agent (m)"),
        ("response_time_s", "response time (s)"),
        ("braking_distance_m", "braking distance (m)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    for ax, (key, label) in zip(axes, metrics):
        values = {
            policy: [x for x in (_num(r[key]) for r in ok if _policy(r) == policy) if x is not None]
            for policy in policies
        }
        edges = _bin_edges([x for v in values.values() for x in v])
        for policy, v in values.items():
            if v:
                ax.hist(v, bins=edges, alpha=0.55, label=f"{policy} (n={len(v)})")
        ax.set_xlabel(label)
        ax.set_ylabel("trials")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no trial has this value", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    p = folder / "distributions.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _write_localization(folder: Path, ok: list[dict]) -> list[Path]:
    """The EKF's errors, when the trials localized with it ([] otherwise)."""
    import matplotlib.pyplot as plt

    loc = [(_num(r.get("localization_rmse_m")), _num(r.get("heading_rmse_deg"))) for r in ok]
    loc = [(a, b) for a, b in loc if a is not None and b is not None]
    if not loc:
        return []
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    axes[0].hist([a * 100 for a, _ in loc], bins=30)
    axes[0].set_xlabel("EKF horizontal RMSE (cm)")
    axes[1].hist([b for _, b in loc], bins=30)
    axes[1].set_xlabel("EKF heading RMSE (deg)")
    for ax in axes:
        ax.set_ylabel("trials")
    fig.tight_layout()
    p = folder / "localization.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return [p]


def _fmt(v, f="{:.2f}"):
    return "-" if v is None else f.format(v)


def _page(
    rows: list[dict],
    summary: list[dict],
    settings: dict,
    timing: list[dict],
    images: list[Path],
    not_counted: list[str],
) -> str:
    walls = [x for x in (_num(t.get("trial_wall_s")) for t in timing) if x is not None]
    rows_html = "".join(
        f"<tr><td>{html.escape(s['policy'])}</td><td>{s['trials']}</td><td>{s['errors']}</td><td>{s['collisions']}</td>"
        f"<td>{s['collision_rate']:.3f} [{s['ci_lo']:.3f}, {s['ci_hi']:.3f}]</td><td>{s['stopped']}</td>"
        f"<td>{_fmt(s['min_gap_median_m'])}</td><td>{_fmt(s['response_median_s'])}</td>"
        f"<td>{_fmt(s['junction_clear_median_s'])} ({s['junction_cleared']})</td></tr>"
        for s in summary
    )
    errors = [r for r in rows if r["status"] != "ok"]
    err_html = "".join(f"<li>trial {html.escape(r['trial'])}: {html.escape(r['error'])}</li>" for r in errors[:50])
    images_html = "".join(f'<p><img src="{q.name}" style="max-width:100%"></p>' for q in images)
    bad_html = "".join(f"<li>{html.escape(b)}</li>" for b in not_counted[:50])
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>lbdrake sweep report</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto}}td,th{{padding:2px 8px;border-bottom:1px solid #ddd}}
pre{{background:#f6f6f6;padding:1em;overflow:auto}}</style></head><body>
<h1>Sweep {html.escape(str(settings.get("plan", {}).get("scenario", "")))}</h1>
<p>{len(rows)} trials ({len(errors)} with an error); median trial wall time {_fmt(float(np.median(walls)) if walls else None)} s.</p>
<table><tr><th>policy</th><th>trials</th><th>errors</th><th>collisions</th><th>collision rate [95 % Wilson]</th>
<th>stopped</th><th>median min gap m</th><th>median response s</th><th>median junction clear s (n)</th></tr>{rows_html}</table>
{images_html}
<h2>Errors</h2><ul>{err_html or "<li>none</li>"}</ul>
<h2>Rows not counted</h2><p>{len(not_counted)} lines of results.csv are torn, garbled or not a trial of this sweep's plan.</p>
<ul>{bad_html or "<li>none</li>"}</ul>
<h2>Settings and versions</h2><pre>{html.escape(json.dumps(settings, indent=1))}</pre>
</body></html>
"""
