"""`dclpp-dist report RUN_DIR... [--out DIR]`: success curves, Table I and a CSV of evaluations."""

from __future__ import annotations

import argparse
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "report", help="success curves (PNG), Table I (Markdown) and a CSV from evaluated runs",
        description="Reads each run's checkpoints/*.eval.json (written by `dclpp-dist evaluate`) "
                    "and writes success_curves.png, results.md and results.csv. Every run given "
                    "is included; the final result of a run is its evaluated checkpoint with the "
                    "most env steps. Prints Table I on stdout.")
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR", help="run directory (repeatable)")
    parser.add_argument("--out", default="report", metavar="DIR",
                        help="output directory (default: ./report)")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.report import make_report

    result = make_report(args.run_dirs, args.out)
    sys.stdout.write(result["table"])
    sys.stdout.flush()
    sys.stderr.write(f"wrote {result['png']}, {result['markdown']}, {result['csv']}\n")
    return 0
