"""`dclpp-dist export CHECKPOINT --out policy.onnx`: the deterministic policy as ONNX plus its
sidecar JSON (`dclpp_dist.deploy.export`)."""

from __future__ import annotations

import argparse
import sys

from dclpp_dist.cli_util import print_json


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "export",
        help="export a checkpoint's deterministic policy as ONNX (+ sidecar JSON)",
        description="Writes the actor network of CHECKPOINT (the deterministic action: tanh of "
        "the highest-logit component's mean, learned encodings and motion factor "
        "inside) as an ONNX graph with a dynamic batch dimension, and beside it "
        "<out>.json with what a drive node needs to build the input (variant, "
        "footprint, sensor, bins, limits, state layout, versions).",
    )
    parser.add_argument("checkpoint", metavar="CHECKPOINT", help="checkpoint file (step_*.pt)")
    parser.add_argument(
        "--out",
        default="policy.onnx",
        metavar="FILE",
        help="ONNX file to write (default policy.onnx)",
    )
    parser.add_argument("--json", action="store_true", help="print the sidecar as JSON last")
    parser.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.deploy.export import export_checkpoint, sidecar_path

    sidecar = export_checkpoint(args.checkpoint, args.out)
    sys.stderr.write(
        f"wrote {args.out} and {sidecar_path(args.out)} (variant "
        f"{sidecar['variant']}, step {sidecar['checkpoint_step']})\n"
    )
    if args.json:
        print_json(sidecar)
    return 0
