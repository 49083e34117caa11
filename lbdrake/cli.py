"""lbdrake command line: run a scenario, draw its diagram."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lbdrake.scenario import ScenarioError, load_scenario


def _add_scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="scenario file, e.g. diagrams/blind_corner.yaml")
    p.add_argument("--scenario", required=True, help="scenario name in FILE")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="YAML",
                   help="override as YAML, e.g. 'policy: connected' or 'ego.cruise_speed_mps: 2'; "
                        "repeatable, applied in order")


def _run(args) -> int:
    from pydrake.geometry import Meshcat

    from lbdrake.sim.runner import format_outcome, simulate, write_outputs

    scenario = load_scenario(args.file, args.scenario, args.overrides)
    out = Path(args.out or Path("out") / args.scenario)
    meshcat = Meshcat()
    if args.meshcat:
        print(f"Meshcat live at {meshcat.web_url()} (simulating in real time)", flush=True)
    result = simulate(scenario, name=args.scenario, meshcat=meshcat, record=True,
                      realtime_rate=1.0 if args.meshcat else 0.0)
    paths = write_outputs(result, out)
    print(format_outcome(result.outcome))
    for k, p in paths.items():
        print(f"  {k:<17} {p}")
    if args.meshcat:
        try:
            input(f"The recording is live at {meshcat.web_url()}; press Enter to exit. ")
        except EOFError:
            pass
    return 0


def _diagram(args) -> int:
    import pydot

    from lbdrake.builder import build

    scenario = load_scenario(args.file, args.scenario, args.overrides)
    built = build(scenario)
    dot = built.diagram.GetGraphvizString(max_depth=1)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    (graph,) = pydot.graph_from_dot_data(dot)
    if out.suffix == ".dot":
        out.write_text(dot)
    else:
        graph.write(str(out), format=out.suffix.lstrip(".") or "svg")
    print(f"wrote {out}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lbdrake", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="simulate a scenario, print the outcome, write summary, "
                                     "time series and replay.html")
    _add_scenario_args(run)
    run.add_argument("--out", help="output folder (default out/SCENARIO)")
    run.add_argument("--meshcat", action="store_true", help="serve Meshcat live and print its URL")
    run.set_defaults(func=_run)
    dia = sub.add_parser("diagram", help="write the Graphviz picture of the built diagram")
    _add_scenario_args(dia)
    dia.add_argument("--out", required=True, help="output file (.svg, .png or .dot)")
    dia.set_defaults(func=_diagram)
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ScenarioError as e:
        print(f"lbdrake: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
