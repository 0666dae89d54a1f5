"""`dclpp-dist report RUN_DIR... [--out DIR]`: success curves, Table I and a CSV of evaluations."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "report",
        help="success curves (PNG), Table I (Markdown) and a CSV from evaluated runs",
        description="Reads each run's checkpoints/*.eval.json (written by `dclpp-dist evaluate`) "
        "and writes success_curves.png, results.md and results.csv. Every run given "
        "is included; the final result of a run is its evaluated checkpoint with the "
        "most env steps. Prints Table I on stdout.",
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
        help="state the scenario's obstacle density (area fraction, mean free "
        "path) over the validation layouts, from the first run's config",
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.evaluation.report import make_report

    density = None
    if args.density:
        density = _scenario_density(args.run_dirs[0])
    result = make_report(args.run_dirs, args.out, args.baselines, density)
    sys.stdout.write(result["table"])
    sys.stdout.flush()
    sys.stderr.write(f"wrote {result['png']}, {result['markdown']}, {result['csv']}\n")
    return 0


def _scenario_density(run_dir: str) -> dict:
    import json
    from pathlib import Path

    from dclpp_dist.config import Config, config_from_dict
    from dclpp_dist.sim.density import scenario_density

    try:
        cfg = config_from_dict(json.loads((Path(run_dir) / "config.json").read_text()))
    except (OSError, ValueError):
        cfg = Config()
    return scenario_density(cfg.scenario)
