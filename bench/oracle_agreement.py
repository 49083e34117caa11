"""Does the oracle reference earn its label? make sweep's trials (the oracle reference) paired
with make sweep-sensors' (the same draws and seeds on the sensor stack), trial by trial.

    .venv/bin/python bench/oracle_agreement.py [--oracle out/sweep] [--sensors out/sweep-sensors] [--out FILE.md]

Prints, overall and per policy: pairs, outcome-class agreement (collision / cleared / held) with
its Wilson 95 % interval, each stack's collision rate with its interval and whether each rate
lies inside the other's interval; then every disagreement with what tells the stacks apart
(first report of the threat, brake onset, minimum gap). Reads whatever trials both folders have
finished, so it can be run while make sweep-sensors is still going.
"""

import argparse
import sys
from pathlib import Path

from lbdrake.evaluation.report import _flag, _num, wilson_interval
from lbdrake.evaluation.sweep import read_rows

GOAL = 0.95


def outcome_class(r: dict) -> str:
    if _flag(r["collision"]):
        return "collision"
    return "cleared" if _num(r.get("junction_clear_s")) is not None else "held"


def pairs(oracle_dir: Path, sensors_dir: Path) -> list[tuple[dict, dict]]:
    _, oracle = read_rows(oracle_dir / "results.csv")
    _, sensors = read_rows(sensors_dir / "results.csv")
    by_trial = {r["trial"]: r for r in oracle if r["status"] == "ok"}
    out = []
    for s in sensors:
        o = by_trial.get(s["trial"])
        if o is None or s["status"] != "ok":
            continue
        if (o["seed"], o["vary:policy"]) != (s["seed"], s["vary:policy"]):
            sys.exit(f"trial {s['trial']}: the two folders hold different plans (seed or policy differ)")
        out.append((o, s))
    return sorted(out, key=lambda p: int(p[0]["trial"]))


def table(ps: list[tuple[dict, dict]]) -> list[str]:
    lines = [
        "| policy | pairs | same outcome class | 95 % interval | collisions oracle | collisions sensors "
        "| each rate inside the other's 95 % interval |",
        "|---|---|---|---|---|---|---|",
    ]
    groups = [("all", ps)] + [
        (pol, [p for p in ps if p[0]["vary:policy"] == pol]) for pol in sorted({p[0]["vary:policy"] for p in ps})
    ]
    for name, g in groups:
        n = len(g)
        agree = sum(outcome_class(o) == outcome_class(s) for o, s in g)
        lo, hi = wilson_interval(agree, n)
        ko = sum(_flag(o["collision"]) for o, _ in g)
        ks = sum(_flag(s["collision"]) for _, s in g)
        (olo, ohi), (slo, shi) = wilson_interval(ko, n), wilson_interval(ks, n)
        inside = olo <= ks / max(n, 1) <= ohi and slo <= ko / max(n, 1) <= shi
        met = "met" if agree / max(n, 1) >= GOAL else "**not met**"
        lines.append(
            f"| {name} | {n} | {agree} ({100 * agree / max(n, 1):.1f} %, {met}) | {100 * lo:.1f}–{100 * hi:.1f} % "
            f"| {ko} ({100 * ko / max(n, 1):.1f} %, {100 * olo:.1f}–{100 * ohi:.1f} %) "
            f"| {ks} ({100 * ks / max(n, 1):.1f} %, {100 * slo:.1f}–{100 * shi:.1f} %) | {'yes' if inside else 'no'} |"
        )
    return lines


def disagreements(ps: list[tuple[dict, dict]]) -> list[str]:
    def f(v, fmt="{:.2f}"):
        x = _num(v)
        return "-" if x is None else fmt.format(x)

    lines = [
        "| trial | policy | oracle → sensors | agent speed, start | v2i latency, loss | threat first reported "
        "(o / s) | brake onset (o / s) | min gap m (o / s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for o, s in ps:
        if outcome_class(o) == outcome_class(s):
            continue
        lines.append(
            f"| {o['trial']} | {o['vary:policy']} | {outcome_class(o)} → {outcome_class(s)} "
            f"| {f(o['vary:agents[0].speed_mps'])} m/s, {f(o['vary:agents[0].start_s_m'])} m "
            f"| {f(o['vary:v2i.latency_s'])} s, {f(o['vary:v2i.loss'])} "
            f"| {f(o['threat_first_observable_s'])} / {f(s['threat_first_observable_s'])} s "
            f"| {f(o['brake_onset_s'])} / {f(s['brake_onset_s'])} s | {f(o['min_gap_m'])} / {f(s['min_gap_m'])} |"
        )
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--oracle", default="out/sweep")
    ap.add_argument("--sensors", default="out/sweep-sensors")
    ap.add_argument("--out", help="also write the tables to this Markdown file")
    args = ap.parse_args()
    ps = pairs(Path(args.oracle), Path(args.sensors))
    text = ["Oracle reference vs sensor stack, make sweep's plan, paired by trial:", ""] + table(ps)
    text += ["", "Disagreements:", ""] + disagreements(ps)
    print("\n".join(text))
    if args.out:
        Path(args.out).write_text("\n".join(text) + "\n")


if __name__ == "__main__":
    main()
