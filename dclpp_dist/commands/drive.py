"""`dclpp-dist drive --policy policy.onnx --connect ENDPOINT [--prefix KEY]`: an exported policy
driving a robot over Zenoh (`dclpp_dist.deploy.drive`, `dclpp_dist.deploy.drive_node`)."""

from __future__ import annotations

import argparse

from dclpp_dist.cli_util import positive_number
from dclpp_dist.errors import UserError

_positive = positive_number("a positive number")


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "drive",
        help="drive a robot over Zenoh with an exported policy",
        description="Subscribes to <prefix>/scan, <prefix>/odom and <prefix>/goal, builds the "
        "observation exactly as training does, runs the ONNX policy and publishes "
        "the velocity command on <prefix>/cmd_vel for every scan. Without a scan "
        "for --scan-timeout-s, or without odometry or goal, it publishes zero "
        "velocity and says why on <prefix>/status. The wire format is in "
        "docs/deploy.md.",
    )
    parser.add_argument(
        "--policy",
        required=True,
        metavar="FILE",
        help="ONNX file written by `dclpp-dist export` (its .json beside it)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="Zenoh endpoint of the robot side, e.g. tcp/192.168.1.10:7447",
    )
    parser.add_argument(
        "--prefix",
        default="dclpp/robot",
        metavar="KEY",
        help="key prefix of the robot's keys (default dclpp/robot)",
    )
    parser.add_argument(
        "--scan-timeout-s",
        type=_positive,
        default=0.3,
        metavar="S",
        help="stop when no scan came for this long (default 0.3)",
    )
    parser.add_argument(
        "--odometry-timeout-s",
        type=_positive,
        default=0.3,
        metavar="S",
        help="stop when odometry is older than this at a scan (default 0.3)",
    )
    parser.add_argument(
        "--accel-v-mps2",
        type=_positive,
        default=None,
        metavar="A",
        help="a_v,max of the state when the goal has none (default: the training range's midpoint)",
    )
    parser.add_argument(
        "--accel-omega-radps2",
        type=_positive,
        default=None,
        metavar="A",
        help="a_omega,max likewise",
    )
    parser.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 config passed through")
    parser.add_argument(
        "--max-seconds",
        type=_positive,
        default=None,
        metavar="S",
        help="exit after this long (default: run until SIGINT/SIGTERM)",
    )
    parser.set_defaults(handler=run)


def _check_endpoint(endpoint: str) -> None:
    proto, sep, address = endpoint.partition("/")
    _host, colon, port = address.rpartition(":")
    if not sep or not colon or not port.isdigit() or not proto:
        raise UserError(
            f"--connect {endpoint!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447"
        )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from dclpp_dist.deploy.drive import DriveSettings
    from dclpp_dist.transport.keys import valid_prefix

    for endpoint in args.connect:
        _check_endpoint(endpoint)
    if not valid_prefix(args.prefix):
        raise UserError(
            f"--prefix {args.prefix!r}: expected '/'-separated letters, digits, "
            "'-' or '_' (no wildcards)"
        )
    if args.zenoh_config and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config: file not found: {args.zenoh_config}")
    from dclpp_dist.deploy.onnx_policy import OnnxPolicy

    OnnxPolicy.load(args.policy)  # a bad policy or sidecar is a UserError before Zenoh starts
    from dclpp_dist.deploy.drive_node import drive_main

    settings = DriveSettings(
        scan_timeout_s=args.scan_timeout_s,
        odometry_timeout_s=args.odometry_timeout_s,
        accel_v_max_mps2=args.accel_v_mps2,
        accel_omega_max_radps2=args.accel_omega_radps2,
    )
    return drive_main(
        args.policy,
        list(args.connect),
        args.prefix,
        settings,
        zenoh_config=args.zenoh_config,
        max_seconds=args.max_seconds,
    )
