"""`dclpp-dist router`: a Zenoh router (a session in router mode) that learner, actors and
`status` reach each other through, e.g. in docker/compose.yaml: no zenohd binary needed."""

from __future__ import annotations

import sys
import time

POLL_S = 0.2
"""How often the router checks for SIGINT/SIGTERM [s]."""


def register(subparsers) -> None:
    p = subparsers.add_parser("router", help="run a Zenoh router for learner, actors and status")
    p.add_argument(
        "--listen",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="also connect to this endpoint (another router)",
    )
    p.add_argument(
        "--zenoh-config", metavar="FILE", help="Zenoh JSON5 config passed through (TLS, auth)"
    )
    p.set_defaults(handler=run)


def run(args) -> int:
    from dclpp_dist.errors import UserError
    from dclpp_dist.runtime.processes import StopFlag
    from dclpp_dist.runtime.supervisor import check_listen_endpoint
    from dclpp_dist.transport.bus import BusError
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    for endpoint in args.listen:
        check_listen_endpoint(endpoint)
    stop = StopFlag().install()
    try:
        bus = ZenohBus.open(
            "router", listen=args.listen, connect=args.connect, config_file=args.zenoh_config
        )
    except BusError as exc:
        raise UserError(str(exc)) from None
    print(f"dclpp-dist: router listening on {','.join(args.listen)}", file=sys.stderr, flush=True)
    try:
        while not stop():
            time.sleep(POLL_S)
    finally:
        bus.close()
    print(f"dclpp-dist: router stopped by {stop.describe()}", file=sys.stderr, flush=True)
    return 0
