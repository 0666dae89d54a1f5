"""`dclpp-dist bench <what>`: micro- and macro-benchmarks, each printing a JSON object last."""

from __future__ import annotations

import importlib

BENCH_MODULES = (
    "dclpp_dist.benchmarks.drive",
    "dclpp_dist.benchmarks.ingest",
    "dclpp_dist.benchmarks.fleet",
    "dclpp_dist.benchmarks.learner",
    "dclpp_dist.benchmarks.obs",
    "dclpp_dist.benchmarks.scaling",
    "dclpp_dist.benchmarks.sim",
    "dclpp_dist.benchmarks.soak",
    "dclpp_dist.benchmarks.transport",
)


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="benchmarks (each prints a JSON object last)")
    benches = parser.add_subparsers(dest="bench", metavar="WHAT", parser_class=type(parser))
    benches.required = True
    for name in BENCH_MODULES:
        importlib.import_module(name).register(benches)
