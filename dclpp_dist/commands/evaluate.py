"""`dclpp-dist evaluate PATH | --expert | --baseline NAME`: deterministic success, collision, timeout rates on the
validation tasks, saved beside each checkpoint (`dclpp_dist.evaluation.evaluate`)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from dclpp_dist.cli_util import add_config_flags, config_from_args, positive_int, print_json
from dclpp_dist.errors import UserError


class ProgressBar:
    """`[evaluate step_000010000.pt] 37/100 tasks  success 41%` on stderr; redrawn in place on a
    terminal, every 10 % as its own line otherwise."""

    def __init__(self, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_tenth: dict[str, int] = {}

    def __call__(self, label: str, done: int, total: int, successes: int) -> None:
        line = f"[evaluate {label}] {done}/{total} tasks  success {100 * successes / done:.0f}%"
        if self.tty:
            self.stream.write("\r" + line + ("\n" if done == total else ""))
        else:
            tenth = 10 * done // total
            if tenth == self._last_tenth.get(label, -1) and done != total:
                return
            self._last_tenth[label] = tenth
            self.stream.write(line + "\n")
        self.stream.flush()


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="evaluate checkpoints (or the PID expert) on the validation tasks",
        description="Plays the first --tasks of the 100 fixed validation tasks (seeds "
        "4000001-4000100) with the deterministic policy in parallel worker processes "
        "and writes <checkpoint>.eval.json and .eval.csv beside each checkpoint "
        "(.eval.Ntasks.json/.csv for N < 100 tasks, so a quick look never replaces the "
        "protocol's result). PATH is one checkpoint or a run directory (every checkpoint "
        "without an evaluation on --tasks tasks). An existing evaluation on as many tasks is "
        "kept unless --force. Results do not depend on --workers.",
    )
    parser.add_argument("path", nargs="?", metavar="PATH", help="checkpoint file or run directory")
    parser.add_argument(
        "--expert",
        action="store_true",
        help="evaluate the PID expert instead (same as --baseline pid)",
    )
    parser.add_argument(
        "--baseline",
        choices=("pid", "avoider", "random", "still"),
        default=None,
        help="evaluate a baseline instead: the PID expert, the privileged avoider (a "
        "sampling planner that sees the true obstacle states), uniformly random "
        "actions (seeded per task) or standing still (scenario from --config/--set)",
    )
    parser.add_argument(
        "--tasks",
        type=positive_int,
        default=100,
        metavar="N",
        help="validation tasks to play, the first N of 100 (default 100)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="worker processes (default min(4, CPU count))",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace an existing evaluation on the same number of tasks",
    )
    parser.add_argument(
        "--empty-scan",
        action="store_true",
        help="ablation: the policy sees every scan bin empty (no obstacle in "
        "range); one checkpoint file only, results are printed, not written",
    )
    parser.add_argument(
        "--json", action="store_true", help="print the results as one JSON object last on stdout"
    )
    parser.add_argument(
        "--out",
        metavar="FILE",
        help="with --expert/--baseline: also write the result document (with episodes) here",
    )
    add_config_flags(parser)
    parser.set_defaults(handler=run)


def _check_args(args: argparse.Namespace) -> None:
    if args.expert and args.baseline not in (None, "pid"):
        raise UserError("--expert is --baseline pid; give one of them")
    if args.expert:
        args.baseline = "pid"
    args.expert = args.baseline is not None
    if args.expert == bool(args.path):
        raise UserError(
            "give a checkpoint or run directory PATH, or --expert/--baseline NAME (not both)"
        )
    if not args.expert:
        if args.out:
            raise UserError(
                "--out applies to --expert only; checkpoint results go beside the checkpoint"
            )
        if args.config or args.overrides:
            raise UserError(
                "--config/--set apply to --expert only; a checkpoint is evaluated "
                "with the config stored in it"
            )
    elif args.force:
        raise UserError("--force applies to checkpoints only")
    if args.empty_scan and args.expert:
        raise UserError("--empty-scan applies to a checkpoint's policy; baselines read no scan")
    if args.empty_scan and not Path(args.path).is_file():
        raise UserError(
            f"--empty-scan evaluates one checkpoint file, not {args.path} (nothing "
            "is written, so a run directory has nothing to skip)"
        )


def _summary_lines(name: str, doc: dict[str, Any]) -> list[str]:
    m = doc["metrics"]
    rates = "  ".join(f"{k} {100 * v:.0f}%" for k, v in m["rates"].items())
    means = ""
    if m["mean_time_to_goal_s"] is not None:
        means = (
            f"  time to goal {m['mean_time_to_goal_s']:.1f} s  path {m['mean_path_length_m']:.1f} m"
        )
    lines = [f"{name}: {rates} ({m['n_tasks']} tasks){means}"]
    for limit, block in m["by_speed_limit"].items():
        lines.append(
            f"  L={limit} m/s: success {100 * block['rates']['success']:.0f}%  "
            f"collision {100 * block['rates']['collision']:.0f}% "
            f"({block['n_tasks']} tasks)"
        )
    return lines


def _result_entry(path: Path, doc: dict[str, Any]) -> dict[str, Any]:
    from dclpp_dist.evaluation.eval_results import eval_json_path

    return {
        "checkpoint": str(path),
        "env_steps": doc["env_steps"],
        "variant": doc["variant"],
        "run_seed": doc["run_seed"],
        "n_tasks": doc["n_tasks"],
        "metrics": doc["metrics"],
        "eval_json": str(eval_json_path(path, doc["n_tasks"])),
    }


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.evaluation import evaluate as ev
    from dclpp_dist.learning.checkpoint import list_checkpoints

    _check_args(args)
    progress = ProgressBar()
    workers = args.workers or ev.default_workers()
    out = sys.stdout if not args.json else sys.stderr
    if args.expert:
        cfg = config_from_args(args)
        if args.out and not Path(args.out).absolute().parent.is_dir():
            raise UserError(f"--out {args.out}: no such directory")
        doc = ev.evaluate_baseline(cfg, args.baseline, args.tasks, workers, progress)
        doc["scenario"] = cfg.to_dict()["scenario"]
        if args.out:
            Path(args.out).write_text(json.dumps(doc, indent=1) + "\n")
            sys.stderr.write(f"wrote {args.out}\n")
        if args.json:
            print_json(
                {
                    "results": [
                        {
                            "agent": doc["agent"],
                            "checkpoint": None,
                            "n_tasks": doc["n_tasks"],
                            "metrics": doc["metrics"],
                        }
                    ],
                    "skipped": [],
                }
            )
        else:
            names = {
                "pid": "PID expert",
                "avoider": "Privileged avoider",
                "random": "Random actions",
                "still": "Standing still",
            }
            out.write("\n".join(_summary_lines(names[args.baseline], doc)) + "\n")
        return 0

    path = Path(args.path)
    if args.empty_scan:
        doc = ev.evaluate_checkpoint(
            path, args.tasks, workers, progress, write=False, empty_scan=True
        )
        if args.json:
            print_json(
                {
                    "results": [
                        {**_result_entry(path, doc), "eval_json": None, "empty_scan": True}
                    ],
                    "skipped": [],
                }
            )
        else:
            out.write("\n".join(_summary_lines(f"{path.name} (empty scan)", doc)) + "\n")
        return 0
    if path.is_file():
        todo, skipped = [path], []
    elif path.is_dir():
        run_dir = ev.resolve_run_dir(path)
        every = list_checkpoints(run_dir)
        if not every:
            raise UserError(f"{path}: no checkpoints (expected {run_dir}/checkpoints/step_*.pt)")
        todo = ev.pending_checkpoints(run_dir, args.tasks, args.force)
        skipped = [c for c in every if c not in todo]
    else:
        raise UserError(f"not a checkpoint or run directory: {path}")

    results = []
    for checkpoint in todo:
        doc = ev.evaluate_checkpoint(checkpoint, args.tasks, workers, progress, force=args.force)
        results.append(_result_entry(checkpoint, doc))
        if not args.json:
            out.write("\n".join(_summary_lines(checkpoint.name, doc)) + "\n")
            out.flush()
    if skipped and not args.json:
        out.write(
            f"skipped {len(skipped)} checkpoint(s) already evaluated on {args.tasks} tasks "
            "(--force re-evaluates)\n"
        )
    if args.json:
        print_json({"results": results, "skipped": [str(c) for c in skipped]})
    return 0
