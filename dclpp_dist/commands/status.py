"""`dclpp-dist status`: a live table (or JSON lines) of a run's processes, from their status topic.

Opens a Zenoh client to the learner's endpoint, subscribes to `dclpp/<run_id>/status/**` keeping
the newest message of each process, and shows `status.format_table` about once a second (the
screen is cleared only on a terminal); above 32 actors it shows `status_summary.format_summary`
instead: per-host rows, the slowest actors and totals. `--json` prints each status object
received as one line. `--once` waits for the learner's status, prints the current view and
exits: 0 when the learner was heard, 2 when it was not within `--timeout` (connecting counts
against the timeout).
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from typing import Any

from dclpp_dist.cli_util import positive_seconds
from dclpp_dist.errors import UserError

DEFAULT_CONNECT = "tcp/127.0.0.1:7447"
REFRESH_S = 1.0
"""Period of the live table [s]."""
SETTLE_S = 1.2
"""--once listens at least this long [s]: every process publishes once a second or faster."""
CAPACITY = 1024
"""Newest status messages held between two drains (one per process is enough)."""
CLEAR = "\x1b[H\x1b[2J"


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "status",
        help="live table of a run's learner and actors (from their status messages)",
        description="Connects to the learner's Zenoh endpoint as a client and shows one row per "
        "process with its rates, plus actor totals, refreshed every second. "
        "--once prints the current view and exits (0: learner heard, 2: not heard "
        "within --timeout).",
    )
    parser.add_argument(
        "--connect",
        default=None,
        metavar="ENDPOINT",
        help=f"the learner's endpoint (default: the --zenoh-config file's "
        f"connect endpoints, else {DEFAULT_CONNECT})",
    )
    parser.add_argument(
        "--run-id",
        default="default",
        metavar="ID",
        help="run id, the key prefix dclpp/<ID>/ (default: default)",
    )
    parser.add_argument(
        "--json",
        action="store_true",
        help="print each status object as one JSON line instead of the table",
    )
    parser.add_argument(
        "--once", action="store_true", help="wait for the learner's status, print once and exit"
    )
    parser.add_argument(
        "--timeout",
        type=positive_seconds,
        default=10.0,
        metavar="S",
        help="seconds to connect and (with --once) hear the learner (default 10)",
    )
    parser.add_argument(
        "--zenoh-config",
        default="",
        metavar="FILE",
        help="Zenoh JSON5 config file (TLS, routers), as for the learner",
    )
    parser.set_defaults(handler=run)


class StatusBoard:
    """The newest valid status message of each process of one run, by key."""

    def __init__(self, keys):
        self.keys = keys
        self.messages: dict[str, dict[str, Any]] = {}
        self.ignored = 0

    def add(self, key: str, payload: bytes) -> dict[str, Any] | None:
        """The decoded message if it is a valid status of this run (then kept), else None."""
        from dclpp_dist.runtime.status import decode_status
        from dclpp_dist.transport.keys import KeyFormatError

        try:
            role, ident = self.keys.parse_status(key)
        except KeyFormatError:
            role, ident = None, None
        message = decode_status(payload)
        if (
            message is None
            or (message["role"], message["id"]) != (role, ident)
            or message["run_id"] != self.keys.run_id
        ):
            self.ignored += 1
            return None
        self.messages[key] = message
        return message

    def has_learner(self) -> bool:
        return any(m["role"] == "learner" for m in self.messages.values())

    def ordered(self) -> list[dict[str, Any]]:
        """Messages with the learner first, then actors by id."""
        return sorted(self.messages.values(), key=lambda m: (m["role"] != "learner", m["id"]))


def _short(exc: Exception) -> str:
    # Zenoh errors end with the Rust source location of the failure: noise for a user.
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", str(exc)).strip()


def _endpoints(args: argparse.Namespace) -> list[str]:
    if args.connect:
        return [args.connect]
    if args.zenoh_config:
        from dclpp_dist.transport.bus import BusError
        from dclpp_dist.transport.zenoh_bus import file_connect_endpoints

        try:
            from_file = file_connect_endpoints(args.zenoh_config)
        except BusError as exc:
            raise UserError(_short(exc)) from None
        if from_file:
            return from_file
    return [DEFAULT_CONNECT]


def _header(run_id: str, where: str, board: StatusBoard) -> str:
    return (
        f"dclpp-dist status: run {run_id} at {where}  {time.strftime('%H:%M:%S')}  "
        f"{len(board.messages)} processes"
    )


def _print_view(args: argparse.Namespace, where: str, board: StatusBoard) -> None:
    from dclpp_dist.cli_util import print_json
    from dclpp_dist.runtime.status_summary import format_view

    if args.json:
        for message in board.ordered():
            print_json(message)
    else:
        sys.stdout.write(
            _header(args.run_id, where, board) + "\n" + format_view(board.messages) + "\n"
        )
        sys.stdout.flush()


def _drain(subscription, board: StatusBoard, on_message=None) -> None:
    while (item := subscription.try_recv()) is not None:
        message = board.add(*item)
        if message is not None and on_message is not None:
            on_message(message)


def _once(args, where, subscription, board, deadline: float) -> int:
    settled = time.monotonic() + SETTLE_S
    while True:
        item = subscription.recv(timeout_s=0.05)
        if item is not None:
            board.add(*item)
        now = time.monotonic()
        if (board.has_learner() and now >= settled) or now >= deadline:
            break
    _drain(subscription, board)
    what = f"run {args.run_id} at {where} within {args.timeout:g} s"
    if not board.messages:
        raise UserError(f"no status from {what}")
    _print_view(args, where, board)
    if not board.has_learner():
        sys.stderr.write(
            f"dclpp-dist: no learner status from {what} "
            f"(heard {len(board.messages)} other processes)\n"
        )
        return 2
    return 0


def _live(args, where, subscription, board) -> int:
    from dclpp_dist.cli_util import print_json
    from dclpp_dist.runtime.status_summary import format_view

    if args.json:
        while True:
            item = subscription.recv(timeout_s=0.5)
            if item is not None:
                message = board.add(*item)
                if message is not None:
                    print_json(message)
    tty = sys.stdout.isatty()
    while True:
        _drain(subscription, board)
        text = _header(args.run_id, where, board) + "\n" + format_view(board.messages) + "\n"
        sys.stdout.write(CLEAR + text if tty else text + "\n")
        sys.stdout.flush()
        next_refresh = time.monotonic() + REFRESH_S
        while (left := next_refresh - time.monotonic()) > 0:
            time.sleep(min(left, 0.1))


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.transport.bus import BusError
    from dclpp_dist.transport.keys import KeyFormatError, Keys
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    # "Until interrupted" must hold when SIGINT came ignored: a shell starts background jobs
    # (`cmd &`) with SIGINT ignored, and children inherit that through exec.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    started = time.monotonic()
    try:
        keys = Keys(args.run_id)
    except KeyFormatError as exc:
        raise UserError(f"--run-id: {exc}") from None
    endpoints = _endpoints(args)
    where = ",".join(endpoints)
    try:
        bus = ZenohBus.open(
            "client",
            connect=endpoints,
            config_file=args.zenoh_config or None,
            connect_timeout_ms=max(1, int(args.timeout * 1000)),
        )
    except BusError as exc:
        raise UserError(
            f"no status from run {args.run_id} at {where} within {args.timeout:g} s "
            f"(cannot connect: {_short(exc)})"
        ) from None
    try:
        subscription = bus.subscribe(keys.status_all(), capacity=CAPACITY, newest_only=True)
        board = StatusBoard(keys)
        if args.once:
            return _once(args, where, subscription, board, started + args.timeout)
        return _live(args, where, subscription, board)
    except KeyboardInterrupt:
        return 0
    except BrokenPipeError:  # `dclpp-dist status --json | head`
        sys.stderr.close()
        return 0
    finally:
        bus.close()
