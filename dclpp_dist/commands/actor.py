"""`dclpp-dist actor`: N actor processes on this machine that connect to a learner."""

from __future__ import annotations

from dclpp_dist.cli_util import positive_int
from dclpp_dist.commands.runflags import add_run_flags, config_from_run_flags


def register(subparsers) -> None:
    p = subparsers.add_parser("actor", help="run N actor processes that connect to a learner")
    add_run_flags(p, learner=False)
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="learner (or router) endpoint, e.g. tcp/10.0.0.5:7447 (repeatable)",
    )
    p.add_argument("--actors", type=positive_int, default=1, help="actor processes (default 1)")
    p.add_argument(
        "--actor-id-base",
        type=actor_id_base,
        default=None,
        metavar="K",
        help="explicit ids K..K+N-1, refused (exit 2) if already alive in the run; "
        "default (or 'auto'): each actor process draws a unique id",
    )
    p.set_defaults(handler=run)


def actor_id_base(text: str) -> int | None:
    """An integer, or `auto` (None): each process draws an id no live actor of the run has."""
    import argparse

    if text == "auto":
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'auto', got {text!r}") from None


def run(args) -> int:
    from dclpp_dist.errors import UserError

    if args.actor_id_base is not None and args.actor_id_base < 0:
        raise UserError("--actor-id-base must be >= 0")
    cfg = config_from_run_flags(args)
    from dclpp_dist.runtime.processes import Endpoints
    from dclpp_dist.runtime.supervisor import run_actors

    connect = args.connect if args.connect is not None else [cfg.transport.connect]
    endpoints = Endpoints(connect=tuple(connect), zenoh_config=cfg.transport.zenoh_config)
    base = args.actor_id_base
    ids = [None] * args.actors if base is None else list(range(base, base + args.actors))
    from dclpp_dist.runtime import wiring

    wiring.setup_logging()
    from dclpp_dist.transport.key_files import run_credentials

    credentials = run_credentials("actor", cfg.transport.keys_dir, cfg.transport.secret_file)
    return run_actors(cfg, endpoints, ids, credentials=credentials)
