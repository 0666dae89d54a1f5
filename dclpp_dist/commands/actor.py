"""`dclpp-dist actor`: N actor processes on this machine that connect to a learner."""

from __future__ import annotations

from dclpp_dist.cli_util import positive_int
from dclpp_dist.commands.runflags import add_run_flags, config_from_run_flags, run_secret


def register(subparsers) -> None:
    p = subparsers.add_parser("actor", help="run N actor processes that connect to a learner")
    add_run_flags(p, learner=False)
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="learner (or router) endpoint, e.g. tcp/10.0.0.5:7447 (repeatable)")
    p.add_argument("--actors", type=positive_int, default=1, help="actor processes (default 1)")
    p.add_argument("--actor-id-base", type=actor_id_base, default=0, metavar="K",
                   help="ids K..K+N-1; give each machine its own range (default 0); 'auto' "
                        "derives K from the host name and container id (for scaled containers)")
    p.set_defaults(handler=run)


def actor_id_base(text: str) -> int:
    """An integer, or `auto`: a base from the host name, so replicas never share actor ids."""
    import argparse
    import socket
    import zlib

    if text == "auto":
        name = socket.gethostname() + container_id()
        return zlib.crc32(name.encode()) % 1_000_000 * 100
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'auto', got {text!r}") from None


def container_id(mountinfo_path: str = "/proc/self/mountinfo") -> str:
    """The Docker container this process runs in, or "" outside one.

    Replicas on `network_mode: host` share the host's name, so the name alone does not tell
    them apart; Docker bind-mounts /etc/hostname from /var/lib/docker/containers/<id>/.
    """
    import re

    try:
        with open(mountinfo_path, encoding="utf-8", errors="replace") as f:
            found = re.search(r"/containers/([0-9a-f]{64})/", f.read())
    except OSError:
        return ""
    return found.group(1) if found else ""


def run(args) -> int:
    from dclpp_dist.errors import UserError

    if args.actor_id_base < 0:
        raise UserError("--actor-id-base must be >= 0")
    cfg = config_from_run_flags(args)
    from dclpp_dist.launch.processes import Endpoints
    from dclpp_dist.launch.supervisor import run_actors

    connect = args.connect if args.connect is not None else [cfg.transport.connect]
    endpoints = Endpoints(connect=tuple(connect), zenoh_config=cfg.transport.zenoh_config)
    ids = list(range(args.actor_id_base, args.actor_id_base + args.actors))
    from dclpp_dist.launch import wiring

    wiring.setup_logging()
    return run_actors(cfg, endpoints, ids, secret=run_secret(cfg))
