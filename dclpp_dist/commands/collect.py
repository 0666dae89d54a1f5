"""`dclpp-dist collect RUN_DIR... --out results/`: copy each run's small outputs for committing."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "collect",
        help="copy runs' small outputs (config, evaluations, logs, final policy)",
        description="For each RUN_DIR writes OUT/<name of RUN_DIR>/ with config.json, "
        "run_log.jsonl, run_info.json (status, env steps, wall time, commits, "
        "machine), every checkpoint's .eval.json/.eval.csv/.health.json, the CSV "
        "logs and the final checkpoint's policy only (loadable by evaluate and "
        "render). Replay buffers and optimiser state are left out.",
    )
    parser.add_argument("run_dirs", nargs="+", metavar="RUN_DIR")
    parser.add_argument(
        "--out", required=True, metavar="DIR", help="parent directory of the copies"
    )
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.errors import UserError
    from dclpp_dist.evaluation.results_bundle import collect_run

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    for d in args.run_dirs:
        if not Path(d).is_dir():
            raise UserError(f"run directory not found: {d}")
    for d in args.run_dirs:
        info = collect_run(d, out / Path(d).resolve().name)
        wall = info["wall_time_s"]
        sys.stdout.write(
            f"{Path(d).name}: {info['status']}, {info['env_steps']:,} env steps, "
            f"wall {'?' if wall is None else f'{wall / 3600:.2f} h'} -> "
            f"{out / Path(d).resolve().name}\n"
        )
    return 0
