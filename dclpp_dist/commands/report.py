"""`dclpp-dist report RUN_DIR... [--out DIR]`: success curves, Table I and a CSV of evaluations."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "report",
        help="success curves (PNG), Table I (Markdown) and a CSV from evaluated runs",
        description="Reads each run's checkpoints/*.eval.json (written by `dclpp-dist evaluate`) "
        "and writes success_curves.png, results.md and results.csv, one section per scenario. "
        "Every run given is included; the final result of a run is its evaluated checkpoint "
        "with the most env steps, on the most tasks it was evaluated on. Table I gives each "
        "run's Wilson 95 % interval, the value across seeds (t interval from 3 seeds, else the "
        "range) and the last-5 mean; arms are compared task by task (exact McNemar, "
        "bootstrap). Prints Table I on stdout.",
    )
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directory (repeatable)")
    parser.add_argument(
        "--out", default="report", metavar="DIR", help="output directory (default: ./report)"
    )
    parser.add_argument(
        "--baselines",
        nargs="+",
        default=[],
        metavar="FILE",
        help="baseline result documents (`evaluate --baseline NAME --out FILE`) "
        "to tabulate next to the runs",
    )
    parser.add_argument(
        "--density",
        action="store_true",
        help="state each scenario's obstacle density (area fraction, mean free "
        "path) over the validation layouts, from its runs' stored config",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.evaluation.report import make_report
    from dclpp_dist.evaluation.runs import scenario_label

    result = make_report(
        args.run_dirs, args.out, args.baselines, _scenario_density if args.density else None
    )
    tables = result["tables"]
    for key, table in tables.items():
        if len(tables) > 1:
            sys.stdout.write(f"On {scenario_label(key)}:\n")
        sys.stdout.write(table)
    sys.stdout.flush()
    sys.stderr.write(
        f"wrote {', '.join(str(p) for p in result['pngs'])}, {result['markdown']}, "
        f"{result['csv']}\n"
    )
    return 0


def _scenario_density(stored_scenario: dict) -> dict:
    """The obstacle density of a run's stored scenario over the validation layouts."""
    from dclpp_dist.config import config_from_dict
    from dclpp_dist.sim.density import scenario_density

    return scenario_density(config_from_dict({"scenario": stored_scenario}).scenario)
