"""Command line: thin wrappers over library calls."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from lpac_physics.config import (
    CONTROLLER_NAMES,
    ConfigError,
    Scenario,
    load_scenario,
    use_field_file,
)


def _scenario_with_overrides(args: argparse.Namespace) -> Scenario:
    from lpac_physics.world import loaders

    scenario = load_scenario(args.scenario)
    changes: dict[str, object] = {}
    if args.controller:
        changes["run.controllers"] = tuple(args.controller)
    if args.seed is not None:
        changes["seed"] = args.seed
    if args.steps is not None:
        changes["run.steps"] = args.steps
    if args.idf is not None:
        path = Path(args.idf).resolve()
        loaders.load_grid(path)  # fail now, with the file's own message
        scenario = use_field_file(scenario, "idf_file", str(path))
    if args.positions is not None:
        path = Path(args.positions).resolve()
        count = len(loaders.load_positions(path))
        changes.update({"robots.positions_file": str(path), "robots.count": count})
    return scenario.replace(**changes) if changes else scenario


def cmd_run(args: argparse.Namespace) -> int:
    from lpac_physics.sim.experiment import run_scenario
    from lpac_physics.sim.outputs import summary_table, write_run

    scenario = _scenario_with_overrides(args)
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    progress = False if args.quiet else None
    results = run_scenario(scenario, progress=progress)
    write_run(out, scenario, results)
    if not args.quiet:
        print(summary_table(results))
        print(f"wrote {out}/summary.json, cost.csv, cost.png, scenario.toml")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from lpac_physics import bench

    if args.scaling:
        print(bench.scaling_markdown(bench.scaling(repeats=args.repeats)))
        return 0
    figures = bench.paper_setting(repeats=args.repeats)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            print(f"{key:>24}: {value:.4g}")
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from lpac_physics.config import schema_rows

    print("| key | type | default | unit / allowed | meaning |")
    print("| --- | --- | --- | --- | --- |")
    for row in schema_rows():
        print("| " + " | ".join(f"`{c}`" if i in (0, 2) else c for i, c in enumerate(row)) + " |")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lpac-physics", description="LPAC multi-robot coverage control."
    )
    sub = parser.add_subparsers(dest="command", required=True)

    run = sub.add_parser("run", help="run controllers on a scenario (default: the paper's)")
    run.add_argument("scenario", nargs="?", help="scenario TOML; omitted = the paper's setting")
    run.add_argument(
        "--controller", action="append", metavar="NAME",
        help=f"controller to run (repeatable): {', '.join(CONTROLLER_NAMES)}",
    )  # fmt: skip
    run.add_argument("--seed", type=int, help="override the scenario's seed")
    run.add_argument("--steps", type=int, help="override run.steps")
    run.add_argument("--out", help="output folder (default runs/<scenario name>)")
    run.add_argument("--idf", help="importance grid file (.npy/.npz) replacing the world")
    run.add_argument("--positions", help="initial positions file (x,y per line)")
    run.add_argument("--quiet", action="store_true", help="no progress bar or table")
    run.set_defaults(func=cmd_run)

    bench = sub.add_parser("bench", help="time the core operations at the paper's setting")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=int, default=200, help="timed repeats per figure")
    bench.add_argument("--scaling", action="store_true", help="step time vs robots and world size")
    bench.set_defaults(func=cmd_bench)

    schema = sub.add_parser("schema", help="print the scenario schema as a Markdown table")
    schema.set_defaults(func=cmd_schema)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, ValueError, OSError) as err:
        print(f"lpac-physics: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("lpac-physics: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
