"""Closed loop over Zenoh: an IR-SIM robot behind the drive keys, a real `dclpp-dist drive`
process: lock-step episodes equal to `evaluate`'s, then the node's safety stop on the live bus."""

import time

import numpy as np
import pytest

from dclpp_dist.deploy.closed_loop import (
    play_lockstep,
    play_realtime,
    publish_step,
    spawn_drive,
    stop_drive,
    wait_for_drive,
)
from dclpp_dist.deploy.export import export_checkpoint
from dclpp_dist.deploy.sim_robot import SimRobot
from dclpp_dist.evaluation.evaluate import (
    PolicyAgent,
    load_for_evaluation,
    make_policy,
    run_episode,
)
from dclpp_dist.sim.env import NavEnv, validation_tasks
from dclpp_dist.transport.drive_messages import decode_command, decode_drive_status, encode_goal
from dclpp_dist.transport.keys import DriveKeys
from tests.deploy_helpers import write_policy_checkpoint

pytest.importorskip("onnxruntime")
pytestmark = pytest.mark.slow

# Four tasks of the three speed groups; with the tiny scenario (3 obstacles, 60 steps) they end
# in different ways (collision, leaving the world, time-out) for these random policies.
TASKS = [validation_tasks()[i] for i in (0, 1, 2, 40)]
PATH_TOLERANCE_M = 1e-4
"""ONNX and torch actions differ by <= 1e-5 (test_export), so positions agree to well under 1 mm."""


def _reference_paths(loaded):
    """Evaluate's worker code in this process (run_episode), recording every position."""
    cfg = loaded.config
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    policy = make_policy(cfg, loaded.weights)
    paths = []
    for task in TASKS:
        path = []
        run_episode(
            env, policy, task, on_step=lambda e, path=path: path.append(e.world.robot_pose[:2])
        )
        paths.append(path)
    return env, paths


@pytest.mark.parametrize("variant,seed", [("b0", 0), ("g2", 1)])
def test_lockstep_episodes_equal_evaluate_and_the_node_stops_safely(
    tmp_path, free_port, variant, seed, one_torch_thread
):
    """Lock-step episodes equal evaluate's (outcome, steps, path); then, on the same live node:
    malformed frames on every input key are counted, a scan without goal gets a stop, and when
    scans cease the node publishes zero commands and says why on the status key."""
    from dclpp_dist.transport.zenoh_bus import ZenohBus

    ckpt = write_policy_checkpoint(tmp_path / "run", variant, seed=seed)
    onnx = tmp_path / "policy.onnx"
    export_checkpoint(ckpt, onnx)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = DriveKeys(f"test/{variant}")
    bus = ZenohBus.open("peer", listen=[endpoint])
    log = open(tmp_path / "drive.log", "w")
    drive = spawn_drive(str(onnx), endpoint, keys.prefix, log=log)
    try:
        wait_for_drive(bus, keys, drive)
        loaded = load_for_evaluation(ckpt)
        env, expected = _evaluate_in_process(loaded)
        robot = SimRobot(env)
        got = play_lockstep(bus, keys, robot, TASKS, drive=drive)
        realtime = play_realtime(bus, keys, robot, TASKS, n_scans=20, rate_hz=20.0)
        _check_safety(bus, keys, robot)
        assert drive.poll() is None  # alive after the bad frames
    finally:
        code = stop_drive(drive)
        bus.close()
        log.close()
    assert code == 0, (tmp_path / "drive.log").read_text()[-2000:]
    # Real time on a loaded machine: most scans are answered; figures are the bench's business.
    assert realtime["answered"] >= 10 and realtime["latency_ms"]["p50"] > 0
    assert realtime["node"]["malformed"] == 0 and realtime["node"]["variant"] == variant
    outcomes = set()
    for episode, (ref, path) in zip(got, expected):
        assert episode["task_seed"] == ref["task_seed"]
        for key in ("steps", "arrived", "collided", "left_world", "truncated"):
            assert episode[key] == ref[key], (episode["task_seed"], key)
        assert abs(episode["path_length_m"] - ref["path_length_m"]) <= PATH_TOLERANCE_M
        assert episode["stops"] == 0
        assert len(episode["path_xy"]) == len(path) == episode["steps"] + 1
        assert np.abs(np.asarray(episode["path_xy"]) - np.asarray(path)).max() <= PATH_TOLERANCE_M
        outcomes.add(
            next(k for k in ("arrived", "collided", "left_world", "truncated") if episode[k])
        )
    assert len(outcomes) >= 2, outcomes  # the episodes are not all alike
    assert all(e["path_length_m"] > 1.0 for e in got)  # the robot moved


def _evaluate_in_process(loaded):
    """Evaluate's worker (`evaluate._build_worker` + `run_episode`) in this process, recording
    every position: the summaries and paths the lock-step episodes must equal."""
    cfg = loaded.config
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    agent = PolicyAgent(make_policy(cfg, loaded.weights))
    out = []
    for task in TASKS:
        path = []
        summary = run_episode(
            env, agent, task, on_step=lambda e, path=path: path.append(e.world.robot_pose[:2])
        )
        out.append((summary, path))
    return env, out


def _check_safety(bus, keys, robot):
    commands = bus.subscribe(keys.cmd_vel, capacity=256)
    statuses = bus.subscribe(keys.status, capacity=256)
    for key in (keys.scan, keys.odom, keys.goal):
        bus.put(key, b"not a frame")
    robot.start(TASKS[1])
    bus.put(keys.goal, b"DCLP")  # truncated: ignored
    bus.put(keys.goal, encode_goal(robot.goal()))
    publish_step(bus, keys, robot, 10_000, time.monotonic())
    driving = _wait(commands, lambda c: c.scan_seq == 10_000)
    assert not driving.stop
    stop = _wait(commands, lambda c: c.scan_seq == -1)  # nothing more: scan timeout
    assert stop.stop and stop.reason == "scan_timeout" and stop.v_mps == stop.omega_radps == 0
    status = _wait(statuses, lambda s: s["reason"] == "scan_timeout", decode_drive_status)
    assert status["state"] == "stopped" and status["malformed"] == 4
    # No `scans_skipped == 0` here: the real-time phase before may skip scans by design when the
    # node falls behind (3 at 20 Hz on a loaded box); lock-step exactness is what the episode
    # comparison with `evaluate` checks.
    assert status["scans"] > 0


def _wait(sub, accept, decode=decode_command, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = sub.recv(0.05)
        if item is not None:
            message = decode(item[1])
            if accept(message):
                return message
    raise AssertionError("no matching message in time")
