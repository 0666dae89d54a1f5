"""Small helpers shared by command modules: config flags, positive-number parsing, JSON output."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from dclpp_dist.config import PROFILES, VARIANTS, Config, load_config
from dclpp_dist.errors import UserError


def positive_int(text: str) -> int:
    try:
        value = int(text.replace("_", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def positive_number(what: str = "a positive number", upper: float = float("inf")):
    """An argparse type: a finite number in (0, upper]; `what` names it in the error message,
    e.g. `positive_number("seconds in (0, 3600]", 3600)`."""
    import math

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (math.isfinite(value) and 0 < value <= upper):
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}")
        return value

    return parse


positive_seconds = positive_number("seconds > 0")
"""Seconds > 0 (finite)."""


def variant_name(text: str) -> str:
    if text not in VARIANTS:
        raise argparse.ArgumentTypeError(
            f"unknown variant {text!r} (choose from {', '.join(VARIANTS)})"
        )
    return text


class _ProfileAction(argparse.Action):
    """`--profile NAME`: the profile's settings go in front of every `--set`, so that an explicit
    `--set` wins wherever it stands on the command line."""

    def __call__(self, parser, namespace, value, option_string=None):
        namespace.profile = value
        namespace.overrides = list(PROFILES[value]) + list(getattr(namespace, "overrides", []))


def add_config_flags(parser: argparse.ArgumentParser) -> None:
    """`--profile NAME`, `--config FILE` (repeatable) and `--set section.key=value` (repeatable)."""
    parser.add_argument(
        "--profile",
        action=_ProfileAction,
        choices=sorted(PROFILES),
        default="default",
        help="named settings: 'default' floors eq. 5 at 1 cm (d + alpha >= 0.01 m) "
        "and trains stably; 'paper-exact' is the paper's epsilon = 1e-8, "
        "which can stop a B0 run non-finite in its warm start "
        "(same as --config configs/paper_exact.yaml)",
    )
    parser.add_argument(
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="YAML config file (repeatable; later files win)",
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        dest="overrides",
        help="override one config key, e.g. sac.batch_size=256",
    )


def config_from_args(args: argparse.Namespace, extra: list[str] = ()) -> Config:
    """The validated Config from `--config`, `--set` and command-specific overrides `extra`."""
    return load_config(args.config, list(args.overrides) + list(extra)).checked()


def print_json(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj, sort_keys=True) + "\n")
    sys.stdout.flush()


__all__ = [
    "UserError",
    "add_config_flags",
    "config_from_args",
    "positive_int",
    "print_json",
    "variant_name",
]
