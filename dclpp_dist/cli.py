"""dclpp-dist: distributed DCLP++ navigation training (learner + actors over Zenoh).

Each command lives in `dclpp_dist/commands/<name>.py` with `register(subparsers)`; heavy imports
(torch, irsim, zenoh) happen inside the handlers so that `dclpp-dist --help` stays instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from dclpp_dist import __version__
from dclpp_dist.errors import UserError

COMMAND_MODULES = (
    "dclpp_dist.commands.train",
    "dclpp_dist.commands.learner",
    "dclpp_dist.commands.actor",
    "dclpp_dist.commands.router",
    "dclpp_dist.commands.bench",
    "dclpp_dist.commands.report",
    "dclpp_dist.commands.evaluate",
    "dclpp_dist.commands.render",
    "dclpp_dist.commands.experiment",
    "dclpp_dist.commands.status",
    "dclpp_dist.commands.keys",
    "dclpp_dist.commands.collect",
    "dclpp_dist.commands.export",
    "dclpp_dist.commands.drive",
)


class OneLineParser(argparse.ArgumentParser):
    """argparse that reports a usage mistake as one line on stderr and exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        sys.stderr.write(f"{self.prog}: error: {message} (see --help)\n")
        raise SystemExit(2)


def make_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="dclpp-dist", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"dclpp-dist {__version__}")
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", parser_class=OneLineParser
    )
    subparsers.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = make_parser()
    args = parser.parse_args(argv)
    try:
        code = args.handler(args)
    except UserError as exc:
        sys.stderr.write(f"dclpp-dist: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("dclpp-dist: interrupted\n")
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
