"""Flags shared by `train`, `learner` and `actor`, and their translation into a Config."""

from __future__ import annotations

import argparse
from pathlib import Path

from dclpp_dist.cli_util import add_config_flags, positive_int, variant_name
from dclpp_dist.config import Config, apply_dict, load_config
from dclpp_dist.errors import UserError


def add_run_flags(parser: argparse.ArgumentParser, *, learner: bool) -> None:
    parser.add_argument("--variant", type=variant_name, help="e3, b0 (default), b0_prec, f1, g2")
    parser.add_argument("--run-id", help="Zenoh key prefix of the run (default: default)")
    parser.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="Zenoh JSON5 config passed through (TLS, auth, routers)",
    )
    parser.add_argument(
        "--keys",
        metavar="DIR",
        help="this host's key folder from `dclpp-dist keys init` (DIR/learner on the "
        "learner's host, DIR/<host> on an actor host): sign and verify every message "
        "(sets transport.keys_dir; excludes a run secret)",
    )
    if learner:
        parser.add_argument(
            "--env-steps", type=positive_int, help="environment steps of the run (default 200000)"
        )
        parser.add_argument(
            "--run-dir", help="checkpoints, logs and replay (default runs/<run-id>)"
        )
        parser.add_argument("--device", help="learner device: cpu (default), cuda, cuda:N")
        parser.add_argument(
            "--threads",
            type=positive_int,
            metavar="N",
            help="learner torch threads (default: the CPUs minus one per local actor)",
        )
        parser.add_argument(
            "--resume",
            metavar="RUN_DIR",
            help="continue the run in RUN_DIR from its newest checkpoint",
        )
        parser.add_argument(
            "--auto-resume",
            action="store_true",
            help="continue the run if its run directory holds a checkpoint, "
            "else start it (for restart policies: compose, systemd)",
        )
    add_config_flags(parser)


def config_from_run_flags(args: argparse.Namespace, extra: dict | None = None) -> Config:
    """Defaults < stored config (--resume) < --config files < --set < explicit flags."""
    base = None
    if getattr(args, "resume", None):
        from dclpp_dist.runtime.resume import resume_config

        base = apply_dict(Config(), resume_config(Path(args.resume)), f"{args.resume} (stored)")
    cfg = load_config(args.config, args.overrides, base=base)
    flags: dict[str, dict] = {"run": {}, "observation": {}, "sac": {}, "transport": {}}
    if args.variant:
        flags["observation"]["variant"] = args.variant
    if args.run_id:
        flags["run"]["run_id"] = args.run_id
    if getattr(args, "env_steps", None):
        flags["run"]["env_steps"] = args.env_steps
    if getattr(args, "device", None):
        flags["sac"]["device"] = args.device
    if getattr(args, "threads", None):
        flags["sac"]["threads"] = args.threads
    if getattr(args, "resume", None):
        flags["run"]["run_dir"] = args.resume
    elif getattr(args, "run_dir", None):
        flags["run"]["run_dir"] = args.run_dir
    elif args.run_id and cfg.run.run_dir == Config().run.run_dir:
        flags["run"]["run_dir"] = f"runs/{args.run_id}"
    if args.zenoh_config:
        flags["transport"]["zenoh_config"] = args.zenoh_config
    if getattr(args, "keys", None):
        flags["transport"]["keys_dir"] = args.keys
    for section, values in (extra or {}).items():
        flags.setdefault(section, {}).update(values)
    cfg = apply_dict(cfg, {k: v for k, v in flags.items() if v}, "command line")
    if getattr(args, "resume", None) and base is not None:
        stored_variant = base.observation.variant
        if cfg.observation.variant != stored_variant:
            raise UserError(
                f"--resume {args.resume}: the run is of variant {stored_variant!r}, "
                f"not {cfg.observation.variant!r}"
            )
    cfg = cfg.checked()
    if cfg.transport.zenoh_config:
        check_zenoh_config(cfg.transport.zenoh_config)
    return cfg


def check_zenoh_config(path: str) -> None:
    """A UserError for a Zenoh config file that no session could open with (bad JSON5, a
    password left at CHANGE-ME, an unreadable user dictionary), before any process starts."""
    from dclpp_dist.transport.bus import BusError
    from dclpp_dist.transport.zenoh_bus import make_config

    try:
        make_config("client", config_file=path)
    except BusError as exc:
        raise UserError(str(exc)) from None


def resolve_auto_resume(args: argparse.Namespace) -> None:
    """With --auto-resume, set `args.resume` to the run directory if it holds a checkpoint.

    The run directory is the one a fresh start would use (--run-dir, --run-id, --config, --set).
    """
    if not getattr(args, "auto_resume", False):
        return
    if args.resume:
        raise UserError("--auto-resume and --resume exclude each other: use one")
    import sys

    from dclpp_dist.learning.checkpoint import latest_checkpoint

    run_dir = Path(config_from_run_flags(args).run.run_dir)
    newest = latest_checkpoint(run_dir)
    if newest is None:
        print(
            f"dclpp-dist: --auto-resume: {run_dir} holds no checkpoint, starting a new run",
            file=sys.stderr,
            flush=True,
        )
        return
    args.resume = str(run_dir)
    config_from_run_flags(args)  # --resume's checks (variant, stored config) before the news
    print(
        f"dclpp-dist: --auto-resume: continuing the run in {run_dir} from {newest.name}",
        file=sys.stderr,
        flush=True,
    )
