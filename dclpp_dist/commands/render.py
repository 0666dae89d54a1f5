"""`dclpp-dist render PATH --task SEED [--out episode.gif] | --expert`: a GIF of one episode."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from dclpp_dist.cli_util import add_config_flags, config_from_args, positive_int, print_json
from dclpp_dist.errors import UserError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "render",
        help="animate one episode of a checkpoint (or the PID expert) as a GIF",
        description="Plays one task with the deterministic policy of a checkpoint (or the PID "
        "expert with --expert) and writes an animated GIF: obstacles, goal, robot, "
        "its path and the LiDAR returns. A validation seed (4000001-4000100) keeps "
        "its speed limit; any other seed draws one.",
    )
    parser.add_argument(
        "path",
        nargs="?",
        metavar="PATH",
        help="checkpoint file, or a run directory (its newest checkpoint)",
    )
    parser.add_argument("--expert", action="store_true", help="render the PID expert instead")
    parser.add_argument("--task", type=int, required=True, metavar="SEED", help="task seed")
    parser.add_argument(
        "--out", default="episode.gif", metavar="FILE", help="GIF to write (default episode.gif)"
    )
    parser.add_argument("--fps", type=positive_int, default=10, help="frames per second (10)")
    parser.add_argument(
        "--every",
        type=positive_int,
        default=1,
        metavar="N",
        help="draw every N-th step (default 1)",
    )
    parser.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="episode step limit (default: the config's scenario.max_steps)",
    )
    parser.add_argument(
        "--json", action="store_true", help="print the episode summary as JSON last on stdout"
    )
    add_config_flags(parser)
    parser.set_defaults(handler=run)


def _checkpoint_path(path: Path) -> Path:
    if path.is_file():
        return path
    if path.is_dir():
        from dclpp_dist.evaluation.evaluate import resolve_run_dir
        from dclpp_dist.learning.checkpoint import latest_checkpoint

        found = latest_checkpoint(resolve_run_dir(path))
        if found is None:
            raise UserError(f"{path}: no checkpoints")
        return found
    raise UserError(f"not a checkpoint or run directory: {path}")


def run(args: argparse.Namespace) -> int:
    if args.expert == bool(args.path):
        raise UserError("give a checkpoint PATH or --expert (not both)")
    if not args.expert and (args.config or args.overrides):
        raise UserError(
            "--config/--set apply to --expert only; a checkpoint renders with the "
            "config stored in it"
        )
    os.environ.setdefault("MPLBACKEND", "Agg")
    from dataclasses import replace

    from dclpp_dist.evaluation import evaluate as ev

    if args.expert:
        from dclpp_dist.sim.expert import PIDExpert

        cfg = config_from_args(args)
        agent = PIDExpert(dt_s=cfg.scenario.step_time_s)
        label = "PID expert"
    else:
        loaded = ev.load_for_evaluation(_checkpoint_path(Path(args.path)))
        cfg = loaded.config
        agent = ev.make_policy(cfg, loaded.weights, loaded.path)
        from dclpp_dist.evaluation.runs import arm_of_config

        # The arm, as report names it (e.g. "b0+paper-exact"), not the bare variant.
        arm, _words = arm_of_config(loaded.config.to_dict(), loaded.meta["variant"])
        label = f"{arm} {loaded.path.name}"
    if args.max_steps:
        cfg = replace(cfg, scenario=replace(cfg.scenario, max_steps=args.max_steps))
    from dclpp_dist.evaluation.render import render_episode
    from dclpp_dist.sim.env import NavEnv

    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    result = render_episode(
        env, agent, args.task, args.out, fps=args.fps, every=args.every, label=label
    )
    s = result["summary"]
    sys.stderr.write(f"wrote {result['path']} ({result['frames']} frames)\n")
    if args.json:
        print_json({"path": str(result["path"]), "frames": result["frames"], "summary": s})
    else:
        from dclpp_dist.evaluation.metrics import outcome

        print(
            f"task {s['task_seed']}: {outcome(s)} after {s['steps']} steps "
            f"({s['time_s']:.1f} s, path {s['path_length_m']:.1f} m)"
        )
    return 0
