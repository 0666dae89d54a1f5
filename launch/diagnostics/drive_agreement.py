"""Why `bench drive --lockstep` and `evaluate` part on trained checkpoints: the same tasks played
three ways, in one process, with no transport and no clock in the way.

    evaluate   `evaluate`'s own loop (`run_episode`): env observation, torch policy, `env.step`
    drive+torch  the drive node's core (`DriveCore`) fed the encoded robot messages of a
               `SimRobot` (wire format included), acting with the checkpoint's torch policy
    drive+onnx   the same core with the exported ONNX policy: what `dclpp-dist drive` runs

If drive+torch equals evaluate on every task and drive+onnx does not, the drive pipeline
(message encoding, observation, state, velocity mapping) is exact and the only difference is
onnxruntime's float rounding (<= 1e-5 per action), which the closed loop amplifies. Prints one
JSON object, then a one-line summary.

    python launch/diagnostics/drive_agreement.py CHECKPOINT [CHECKPOINT...] [--tasks 20]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

FIELDS = ("steps", "arrived", "collided", "left_world", "truncated")
PATH_TOLERANCE_M = 1e-4


class TorchAsOnnx:
    """The checkpoint's torch policy behind `OnnxPolicy`'s interface (sidecar, angles, act)."""

    def __init__(self, policy, onnx_policy) -> None:
        self.policy, self.sidecar, self.angles_rad = (
            policy,
            onnx_policy.sidecar,
            onnx_policy.angles_rad,
        )

    def act(self, points, state):
        return self.policy.act(points, state, deterministic=True)


class Recording:
    """Wraps a policy-like object and keeps every (points, state) it was asked about."""

    def __init__(self, inner) -> None:
        self.inner, self.inputs = inner, []
        self.sidecar = getattr(inner, "sidecar", None)
        self.angles_rad = getattr(inner, "angles_rad", None)

    def act(self, points, state):
        self.inputs.append((np.array(points, np.float32), np.array(state, np.float32)))
        return self.inner.act(points, state)


def play_drive(core_policy, env, task):
    """One task through `DriveCore`, with every frame encoded as the drive node receives it."""
    from dclpp_dist.deploy.drive import DriveCore
    from dclpp_dist.deploy.sim_robot import SimRobot
    from dclpp_dist.transport.drive_messages import encode_goal, encode_odometry, encode_scan

    core = DriveCore(core_policy)
    robot = SimRobot(env)
    robot.start(task)
    core.on_frame("goal", encode_goal(robot.goal()), 0.0)
    seq = 0
    while True:
        now = 0.1 * seq
        core.on_frame("odom", encode_odometry(robot.odometry(seq, now)), now)
        cmd = core.on_frame("scan", encode_scan(robot.scan(seq, now)), now)
        if cmd is None or cmd.stop:
            raise RuntimeError(f"the drive core stopped at scan {seq}: {core.reason}")
        seq += 1
        if robot.apply(cmd.v_mps, cmd.omega_radps):
            return {**robot.summary(), "path_xy": list(robot.path_xy)}


def same(a, b) -> bool:
    return all(a[k] == b[k] for k in FIELDS) and (
        abs(a["path_length_m"] - b["path_length_m"]) <= PATH_TOLERANCE_M
    )


def first_divergence(a, b) -> int | None:
    """The first step at which two paths are more than 1e-9 m apart (None if never)."""
    for i, (p, q) in enumerate(zip(a["path_xy"], b["path_xy"])):
        if np.hypot(p[0] - q[0], p[1] - q[1]) > 1e-9:
            return i
    return (
        None
        if len(a["path_xy"]) == len(b["path_xy"])
        else min(len(a["path_xy"]), len(b["path_xy"]))
    )


def check(checkpoint: Path, n_tasks: int) -> dict:
    from dclpp_dist.deploy.export import export_checkpoint
    from dclpp_dist.deploy.onnx_policy import OnnxPolicy
    from dclpp_dist.evaluation.evaluate import (
        load_for_evaluation,
        make_policy,
        run_episode,
        select_tasks,
    )
    from dclpp_dist.evaluation.metrics import outcome
    from dclpp_dist.sim.env import NavEnv

    loaded = load_for_evaluation(checkpoint)
    cfg = loaded.config
    torch_policy = make_policy(cfg, loaded.weights, loaded.path)
    with tempfile.TemporaryDirectory() as tmp:
        onnx_path = Path(tmp) / "policy.onnx"
        export_checkpoint(checkpoint, onnx_path)
        onnx = OnnxPolicy.load(onnx_path)
        env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
        rows, action_diffs = [], []
        for task in select_tasks(n_tasks):
            path: list = []
            ev = run_episode(
                env,
                torch_policy,
                task,
                on_step=lambda e, path=path: path.append(e.world.robot_pose[:2]),
            )
            ev["path_xy"] = path
            torch_core = Recording(TorchAsOnnx(torch_policy, onnx))
            dt = play_drive(torch_core, env, task)
            do = play_drive(onnx, env, task)
            # ONNX against torch on the very inputs the drive+torch run saw.
            for points, state in torch_core.inputs:
                a = np.asarray(onnx.act(points, state), np.float64)
                b = np.asarray(torch_policy.act(points, state, deterministic=True), np.float64)
                action_diffs.append(float(np.max(np.abs(a - b))))
            rows.append(
                {
                    "task_seed": int(ev["task_seed"]),
                    "evaluate": outcome(ev),
                    "drive_torch": outcome(dt),
                    "drive_onnx": outcome(do),
                    "drive_torch_equal": same(dt, ev),
                    "drive_onnx_equal": same(do, ev),
                    "drive_onnx_same_outcome": outcome(do) == outcome(ev),
                    "onnx_path_diff_m": abs(do["path_length_m"] - ev["path_length_m"]),
                    "onnx_first_divergent_step": first_divergence(do, ev),
                }
            )
    n = len(rows)
    return {
        "checkpoint": str(checkpoint),
        "variant": cfg.observation.variant,
        "tasks": n,
        "drive_torch_equal_to_evaluate": sum(r["drive_torch_equal"] for r in rows),
        "drive_onnx_equal_to_evaluate": sum(r["drive_onnx_equal"] for r in rows),
        "drive_onnx_same_outcome": sum(r["drive_onnx_same_outcome"] for r in rows),
        "success_evaluate": sum(r["evaluate"] == "success" for r in rows),
        "success_drive_onnx": sum(r["drive_onnx"] == "success" for r in rows),
        "onnx_vs_torch_action_max_abs": max(action_diffs),
        "onnx_vs_torch_action_median_abs": float(np.median(action_diffs)),
        "per_task": rows,
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoints", nargs="+", type=Path)
    parser.add_argument("--tasks", type=int, default=20)
    args = parser.parse_args(argv)
    results = [check(c, args.tasks) for c in args.checkpoints]
    print(json.dumps({"results": results}))
    for r in results:
        print(
            f"{r['checkpoint']} ({r['variant']}, {r['tasks']} tasks): drive+torch equals evaluate "
            f"on {r['drive_torch_equal_to_evaluate']}, drive+onnx on "
            f"{r['drive_onnx_equal_to_evaluate']}, same outcome on {r['drive_onnx_same_outcome']} "
            f"(success {r['success_evaluate']} vs {r['success_drive_onnx']}); ONNX - torch action "
            f"max {r['onnx_vs_torch_action_max_abs']:.2e}, median "
            f"{r['onnx_vs_torch_action_median_abs']:.2e}",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
