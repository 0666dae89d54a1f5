"""`dclpp-dist train`: learner + N local actors (or `--serial`: one process) for one run."""

from __future__ import annotations

import sys
from pathlib import Path

from dclpp_dist.cli_util import positive_int
from dclpp_dist.commands.runflags import add_run_flags, config_from_run_flags, resolve_auto_resume


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train one run: learner + N local actors over Zenoh")
    add_run_flags(p, learner=True)
    p.add_argument("--actors", type=positive_int, help="local actor processes (default 2)")
    p.add_argument(
        "--listen",
        default=None,
        help="endpoint the learner listens on (default tcp/127.0.0.1:7447)",
    )
    p.add_argument(
        "--serial",
        action="store_true",
        help="learner and one actor in this process (debugging, tests)",
    )
    p.add_argument(
        "--eval-every",
        type=positive_int,
        metavar="N",
        default=None,
        help="while training, evaluate a checkpoint every N env steps on the 100 "
        "validation tasks, in a separate process",
    )
    p.set_defaults(handler=run)


def run(args) -> int:
    extra = {"run": {"actors": args.actors}} if args.actors else {}
    if args.listen:
        extra.setdefault("transport", {})["listen"] = args.listen
    resolve_auto_resume(args)
    cfg = config_from_run_flags(args, extra)
    run_dir = Path(cfg.run.run_dir)
    from dclpp_dist.runtime import wiring
    from dclpp_dist.runtime.resume import check_fresh_run_dir
    from dclpp_dist.runtime.run_lock import check_run_dir_free

    check_run_dir_free(run_dir)  # first: a live learner there is the real reason
    if not args.resume:
        check_fresh_run_dir(run_dir)
    if not args.serial:
        from dclpp_dist.runtime.supervisor import check_listen_endpoint

        check_listen_endpoint(cfg.transport.listen)
    wiring.setup_logging()
    if args.serial:
        from dclpp_dist.runtime.processes import StopFlag
        from dclpp_dist.runtime.serial import run_serial

        stop = StopFlag().install()
        node = run_serial(cfg, run_dir, resume=bool(args.resume), should_stop=stop)
        if node.failed is not None:
            print(f"error: {node.failed}", file=sys.stderr)
            return 1
        how = f"stopped by {stop.describe()}" if stop() else "finished"
        print(
            f"serial run {how}: {node.env_steps} env steps, {node.learner.updates} updates; "
            f"checkpoints in {run_dir / 'checkpoints'}"
        )
        return 0
    from dclpp_dist.runtime.supervisor import run_training
    from dclpp_dist.transport.key_files import run_credentials

    t = cfg.transport
    credentials = run_credentials("learner", t.keys_dir, t.secret_file)
    actor_credentials = run_credentials("actor", t.keys_dir, t.secret_file)
    eval_watcher = None
    if args.eval_every:
        eval_watcher = start_eval_watcher(run_dir, args.eval_every)
    try:
        return run_training(
            cfg,
            run_dir,
            cfg.transport.listen,
            zenoh_config=cfg.transport.zenoh_config,
            resume=bool(args.resume),
            credentials=credentials,
            actor_credentials=actor_credentials,
        )
    finally:
        if eval_watcher is not None:
            eval_watcher.terminate()
            eval_watcher.join(600)


def start_eval_watcher(run_dir: Path, every_env_steps: int, tasks: int = 100):
    """A spawned process that evaluates new checkpoints of `run_dir` as they appear."""
    import multiprocessing as mp

    from dclpp_dist.evaluation.eval_watcher import watcher_main

    p = mp.get_context("spawn").Process(
        target=watcher_main,
        args=(str(run_dir), tasks),
        kwargs={"every_env_steps": every_env_steps},
        name="dclpp-eval",
    )
    p.start()
    return p
