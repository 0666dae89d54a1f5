"""`dclpp-dist learner`: the learner process alone (actors join with `dclpp-dist actor`)."""

from __future__ import annotations

from dclpp_dist.commands.runflags import add_run_flags, config_from_run_flags, resolve_auto_resume


def register(subparsers) -> None:
    p = subparsers.add_parser("learner", help="run the learner; actors connect to --listen")
    add_run_flags(p, learner=True)
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also connect to this endpoint (e.g. a Zenoh router)",
    )
    p.set_defaults(handler=run)


def run(args) -> int:
    resolve_auto_resume(args)
    cfg = config_from_run_flags(args)
    from pathlib import Path

    from dclpp_dist.runtime.processes import Endpoints, learner_main
    from dclpp_dist.runtime.resume import check_fresh_run_dir
    from dclpp_dist.runtime.supervisor import check_listen_endpoint
    from dclpp_dist.transport.key_files import run_credentials

    listen = args.listen if args.listen is not None else [cfg.transport.listen]
    for endpoint in listen:
        check_listen_endpoint(endpoint)
    from dclpp_dist.runtime.run_lock import check_run_dir_free

    check_run_dir_free(Path(cfg.run.run_dir))  # first: a live learner there is the real reason
    if not args.resume:
        check_fresh_run_dir(Path(cfg.run.run_dir))
    endpoints = Endpoints(
        listen=tuple(listen), connect=tuple(args.connect), zenoh_config=cfg.transport.zenoh_config
    )
    return learner_main(
        cfg.to_dict(),
        cfg.run.run_dir,
        endpoints,
        resume=bool(args.resume),
        credentials=run_credentials("learner", cfg.transport.keys_dir, cfg.transport.secret_file),
    )
