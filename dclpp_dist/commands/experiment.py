"""`dclpp-dist experiment`: train the variant x seed grid, evaluate every run, report over all."""

from __future__ import annotations

import argparse
import sys

from dclpp_dist.cli_util import add_config_flags, positive_int, print_json
from dclpp_dist.config import VARIANTS, load_config
from dclpp_dist.errors import UserError


def _variants(text: str) -> tuple[str, ...]:
    names = tuple(v.strip() for v in text.split(",") if v.strip())
    unknown = [v for v in names if v not in VARIANTS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"unknown variant(s) {', '.join(unknown) or text!r} (choose from {', '.join(VARIANTS)})"
        )
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"variant listed twice in {text!r}")
    return names


def _seeds(text: str) -> tuple[int, ...]:
    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"expected distinct seeds >= 0, got {text!r}")
    return seeds


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "experiment",
        help="train, evaluate and report the variant x seed grid (resumable)",
        description="Runs `train` for every variant and seed one after another (or --parallel "
        "at once) into ROOT/<variant>_seed<seed>, then `evaluate` on every run and "
        "`report` over all of them into ROOT/report. Run it again to continue: "
        "finished runs are skipped, interrupted ones resumed, evaluated checkpoints "
        "not evaluated again.",
    )
    parser.add_argument(
        "--variants",
        type=_variants,
        default=VARIANTS,
        metavar="V,V",
        help=f"variants (default {','.join(VARIANTS)})",
    )
    parser.add_argument(
        "--seeds",
        type=_seeds,
        default=(1, 2, 3, 4, 5),
        metavar="S,S",
        help="training seeds (default 1,2,3,4,5)",
    )
    parser.add_argument(
        "--actors",
        type=positive_int,
        default=None,
        help="actor processes per run (default: the config's run.actors)",
    )
    parser.add_argument(
        "--env-steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="environment steps per run (default: the config's run.env_steps)",
    )
    parser.add_argument(
        "--root",
        default="runs/experiment",
        metavar="DIR",
        help="where the run directories and the report go (runs/experiment)",
    )
    parser.add_argument(
        "--parallel",
        type=positive_int,
        default=1,
        metavar="K",
        help="trainings at once (default 1)",
    )
    parser.add_argument(
        "--tasks",
        type=positive_int,
        default=100,
        metavar="N",
        help="validation tasks per evaluated checkpoint (default 100)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="evaluation worker processes (default min(4, CPU count))",
    )
    parser.add_argument("--device", default=None, help="learner device passed to train")
    parser.add_argument("--dry-run", action="store_true", help="print the plan and stop")
    parser.add_argument("--json", action="store_true", help="print a JSON summary last on stdout")
    parser.add_argument(
        "--skip-training",
        action="store_true",
        help="only evaluate and report the runs as they are (the Slurm report job)",
    )
    slurm = parser.add_argument_group("Slurm (--launcher slurm; docs/cluster.md)")
    slurm.add_argument(
        "--launcher",
        choices=("local", "slurm"),
        default="local",
        help="local: train here (default); slurm: submit one array job of trainings and a "
        "report job after it, with sbatch",
    )
    slurm.add_argument("--partition", default=None, help="sbatch --partition")
    slurm.add_argument("--time", default=None, help="time limit of each run, e.g. 1-00:00:00")
    slurm.add_argument(
        "--cpus-per-run",
        type=positive_int,
        default=None,
        metavar="K",
        help="CPUs of each array task (default: actors + 1)",
    )
    slurm.add_argument(
        "--gpus-per-run",
        type=int,
        default=0,
        metavar="G",
        help="GPUs of each array task (--gres=gpu:G; the learner then runs on cuda)",
    )
    slurm.add_argument(
        "--sbatch-arg",
        action="append",
        default=[],
        metavar="OPT",
        help="one more sbatch option for every job, e.g. --sbatch-arg=--account=proj (repeatable)",
    )
    slurm.add_argument(
        "--signal-lead",
        type=positive_int,
        default=None,
        metavar="S",
        help="SIGTERM this many seconds before --time, for the last checkpoint (default 300)",
    )
    add_config_flags(parser)
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.evaluation.experiment import Grid, plan, run_grid, train_command

    if args.tasks > 100:
        raise UserError(f"--tasks must be in 1..100 (got {args.tasks})")
    cfg = load_config(args.config, args.overrides).checked()
    grid = Grid(
        variants=args.variants,
        seeds=args.seeds,
        env_steps=args.env_steps or cfg.run.env_steps,
        actors=args.actors,
        tasks=args.tasks,
        overrides=tuple(args.overrides),
        config_files=tuple(args.config),
        device=args.device,
    )
    if args.launcher == "slurm":
        return _submit(args, grid, args.actors or cfg.run.actors)
    if args.dry_run:
        actions = plan(grid, args.root)
        for a in actions:
            if a.kind in ("train", "resume"):
                print(f"{a.kind:8s} {a.run_id}: {' '.join(train_command(a, grid, 0)[1:])}")
            elif a.kind == "skip":
                print(f"skip     {a.run_id}: {a.reason}")
            elif a.kind == "evaluate":
                print(f"evaluate {a.run_dir}")
            else:
                print(f"report   {a.run_dir} over {len(a.run_dirs)} runs")
        if args.json:
            print_json(
                {
                    "plan": [
                        {
                            "kind": a.kind,
                            "run_dir": str(a.run_dir),
                            "variant": a.variant,
                            "seed": a.seed,
                            "reason": a.reason,
                        }
                        for a in actions
                    ]
                }
            )
        return 0

    def say(line: str) -> None:
        sys.stderr.write(line + "\n")
        sys.stderr.flush()

    summary = run_grid(
        grid,
        args.root,
        parallel=args.parallel,
        workers=args.workers,
        say=say,
        train=not args.skip_training,
    )
    if args.json:
        print_json(summary)
    if summary["failed"]:
        raise UserError(
            f"{len(summary['failed'])} training(s) failed: "
            f"{', '.join(summary['failed'])} (see their train.log); run the "
            "experiment again to resume them"
        )
    return 0


def _submit(args: argparse.Namespace, grid, actors: int) -> int:
    """`--launcher slurm`: write the scripts under ROOT/slurm, submit them (or print them)."""
    from dclpp_dist.evaluation.slurm_scripts import DEFAULT_SIGNAL_LEAD_S, SlurmOptions
    from dclpp_dist.evaluation.slurm_submit import submit_grid

    if args.gpus_per_run < 0:
        raise UserError(f"--gpus-per-run must be >= 0 (got {args.gpus_per_run})")
    opts = SlurmOptions(
        partition=args.partition,
        time=args.time,
        cpus_per_run=args.cpus_per_run,
        gpus_per_run=args.gpus_per_run,
        sbatch_args=tuple(args.sbatch_arg),
        signal_lead_s=args.signal_lead or DEFAULT_SIGNAL_LEAD_S,
        parallel=args.parallel if args.parallel > 1 else None,
        eval_workers=args.workers,
    )
    summary = submit_grid(grid, args.root, opts, actors, dry_run=args.dry_run, say=print)
    if args.json:
        print_json(summary)
    return 0
