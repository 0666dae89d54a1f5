"""`dclpp-dist bench drive [CHECKPOINT]`: scan -> command latency of a real drive node over Zenoh.

The checkpoint is exported to ONNX, a `dclpp-dist drive` process connects to this process (a
Zenoh peer on loopback, shared memory off), and a simulated IR-SIM robot (`SimRobot`, the
checkpoint's scenario and validation tasks, repeated as episodes end) publishes odometry and a
scan every 1/rate s and applies the newest command at each step. Latency is measured on the
robot's clock from publishing a scan to receiving the command that answers it: both transport
legs, decoding, the observation, onnxruntime and the command's encoding. Without CHECKPOINT an
untrained checkpoint of the paper's network and scenario is made (`--variant`): latency does
not depend on the weights' values. `--lockstep N` first plays N validation tasks in lock-step
and compares them with `evaluate`.
"""

from __future__ import annotations

import argparse
import socket
import sys
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import positive_int, print_json, variant_name
from dclpp_dist.errors import UserError

PREFIX = "dclpp/bench"
PATH_TOLERANCE_M = 1e-4


def register(subparsers) -> None:
    parser = subparsers.add_parser("drive", help="scan -> command latency of the drive node")
    parser.add_argument(
        "checkpoint",
        nargs="?",
        metavar="CHECKPOINT",
        help="checkpoint to export and drive (default: an untrained one)",
    )
    parser.add_argument(
        "--variant",
        type=variant_name,
        default="b0",
        help="variant of the untrained checkpoint (default b0)",
    )
    parser.add_argument(
        "--scans", type=positive_int, default=1000, help="scans in real time (default 1000)"
    )
    parser.add_argument("--rate-hz", type=float, default=10.0, help="scan rate (default 10)")
    parser.add_argument(
        "--lockstep",
        type=int,
        default=0,
        metavar="N",
        help="first play N validation tasks in lock-step against evaluate",
    )
    parser.set_defaults(handler=run)


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def untrained_checkpoint(directory: Path, variant: str) -> Path:
    """A checkpoint of a freshly initialised learner (default config, `variant`)."""
    import torch

    from dclpp_dist.config import load_config
    from dclpp_dist.learning.checkpoint import save_checkpoint
    from dclpp_dist.learning.learner import Learner

    cfg = load_config([], [f"observation.variant={variant}"]).checked()
    learner = Learner(cfg.model, cfg.sac, variant)
    w = learner.policy_weights()
    return save_checkpoint(
        directory,
        0,
        {
            "policy": {k: torch.from_numpy(a) for k, a in w.arrays.items()},
            "policy_version": w.version,
            "motion_lambda": w.motion_lambda,
            "variant": variant,
            "config": cfg.to_dict(),
            "episodes": 0,
            "counters": {"env_steps": 0},
            "learner": learner.state_dict(),
        },
    )


def _lockstep(bus, keys, robot, checkpoint: Path, n_tasks: int, drive) -> dict:
    from dclpp_dist.deploy.closed_loop import play_lockstep
    from dclpp_dist.evaluation.evaluate import evaluate_checkpoint, select_tasks

    tasks = select_tasks(n_tasks)
    got = play_lockstep(bus, keys, robot, tasks, drive=drive)
    expected = evaluate_checkpoint(checkpoint, tasks=n_tasks, workers=1, write=False)["episodes"]
    from dclpp_dist.evaluation.metrics import outcome

    fields = ("steps", "arrived", "collided", "left_world", "truncated")
    equal = [
        all(g[k] == e[k] for k in fields)
        and abs(g["path_length_m"] - e["path_length_m"]) <= PATH_TOLERANCE_M
        for g, e in zip(got, expected)
    ]
    return {
        "tasks": n_tasks,
        "equal_to_evaluate": int(sum(equal)),
        # A trained policy's closed loop amplifies onnxruntime's <= 1e-5 action rounding into
        # other paths (launch/diagnostics/drive_agreement.py): the outcome is what must agree.
        "same_outcome_as_evaluate": int(
            sum(outcome(g) == outcome(e) for g, e in zip(got, expected))
        ),
        "max_path_length_diff_m": max(
            abs(g["path_length_m"] - e["path_length_m"]) for g, e in zip(got, expected)
        ),
        "steps": sum(g["steps"] for g in got),
    }


def run(args: argparse.Namespace) -> int:
    if not (0 < args.rate_hz <= 1000):
        raise UserError(f"--rate-hz must be in (0, 1000], got {args.rate_hz}")
    if not 0 <= args.lockstep <= 100:
        raise UserError(f"--lockstep must be in 0..100, got {args.lockstep}")
    from dclpp_dist.deploy.closed_loop import play_realtime, spawn_drive, stop_drive, wait_for_drive
    from dclpp_dist.deploy.export import export_checkpoint
    from dclpp_dist.deploy.sim_robot import SimRobot
    from dclpp_dist.evaluation.evaluate import load_for_evaluation
    from dclpp_dist.sim.env import NavEnv, validation_tasks
    from dclpp_dist.transport.keys import DriveKeys
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    with tempfile.TemporaryDirectory(prefix="dclpp-bench-drive-") as tmp:
        tmp_dir = Path(tmp)
        checkpoint = (
            Path(args.checkpoint)
            if args.checkpoint
            else untrained_checkpoint(tmp_dir / "run", args.variant)
        )
        loaded = load_for_evaluation(checkpoint)
        onnx = tmp_dir / "policy.onnx"
        sidecar = export_checkpoint(checkpoint, onnx)
        cfg = loaded.config
        endpoint = f"tcp/127.0.0.1:{_free_port()}"
        keys = DriveKeys(PREFIX)
        bus = ZenohBus.open("peer", listen=[endpoint])
        drive = spawn_drive(str(onnx), endpoint, keys.prefix, log=sys.stderr)
        try:
            wait_for_drive(bus, keys, drive)
            robot = SimRobot(NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed))
            result = {
                "variant": sidecar["variant"],
                "checkpoint_step": sidecar["checkpoint_step"],
                "obstacles": cfg.scenario.n_obstacles,
                "beams": cfg.scenario.lidar_beams,
            }
            if args.lockstep:
                result["lockstep"] = _lockstep(bus, keys, robot, checkpoint, args.lockstep, drive)
            started = time.monotonic()
            result.update(
                play_realtime(
                    bus, keys, robot, validation_tasks(), args.scans, rate_hz=args.rate_hz
                )
            )
            result["seconds"] = time.monotonic() - started
        finally:
            stop_drive(drive)
            bus.close()
    print_json(result)
    print(summary_line(result), file=sys.stderr)  # stdout's last line stays the JSON object
    return 0


def summary_line(result: dict) -> str:
    """One line a person reads under the JSON."""
    lat = result.get("latency_ms") or {}
    parts = [
        f"bench drive ({result['variant']}, step {result['checkpoint_step']}): "
        f"{result['answered']}/{result['scans']} scans answered at {result['rate_hz']:g} Hz"
    ]
    if lat:
        parts.append(f"latency p50 {lat['p50']:.1f} ms, p99 {lat['p99']:.1f} ms")
    parts.append(f"{result['late']} late, {sum(result['stops'].values())} safety stops")
    lock = result.get("lockstep")
    if lock:
        parts.append(
            f"lock-step: {lock['same_outcome_as_evaluate']}/{lock['tasks']} tasks with "
            f"evaluate's outcome, {lock['equal_to_evaluate']}/{lock['tasks']} also on its path "
            f"(largest path-length difference {lock['max_path_length_diff_m']:.4f} m)"
        )
    return "; ".join(parts)
