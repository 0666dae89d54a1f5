"""Closed loop: a `SimRobot` behind the drive keys, controlled by a `dclpp-dist drive` process.

Lock-step (`play_lockstep`): the simulator publishes odometry and scan, waits for the command
answering that scan, applies it, and so on; episodes are then those of `evaluate` (the same env,
policy and task), up to the ONNX policy's float rounding. Real time (`play_realtime`): scans at
`rate_hz`, the newest command applied at each step, and the scan -> command latency measured on
the robot's clock (the command echoes the scan's stamp): publication of the scan to reception
of its command, both transport legs and the node's work included.

    drive = spawn_drive("policy.onnx", "tcp/127.0.0.1:7450", "dclpp/sim")
    bus = ZenohBus.open("peer", listen=["tcp/127.0.0.1:7450"])
    wait_for_drive(bus, keys, drive)
    episodes = play_lockstep(bus, keys, SimRobot(env), tasks)
"""

from __future__ import annotations

import collections
import itertools
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from dclpp_dist.transport.drive_messages import (
    decode_command,
    decode_drive_status,
    encode_goal,
    encode_odometry,
    encode_scan,
)
from dclpp_dist.transport.keys import DriveKeys

COMMAND_CAPACITY = 64
_POLL_S = 1e-4


class ClosedLoopError(RuntimeError):
    """The drive node did not answer in time, or exited."""


def spawn_drive(
    policy_path: str, endpoint: str, prefix: str, extra: Sequence[str] = (), log=None
) -> subprocess.Popen:
    """`dclpp-dist drive` as a child process connecting to `endpoint`."""
    cmd = [
        sys.executable,
        "-m",
        "dclpp_dist",
        "drive",
        "--policy",
        str(policy_path),
        "--connect",
        endpoint,
        "--prefix",
        prefix,
        *extra,
    ]
    return subprocess.Popen(cmd, stdout=log or subprocess.DEVNULL, stderr=log or subprocess.DEVNULL)


def wait_for_drive(
    bus, keys: DriveKeys, drive: subprocess.Popen | None, timeout_s: float = 180.0
) -> None:
    """Until the drive node subscribes to the scan key (it imports torch and onnxruntime first)."""
    deadline = time.monotonic() + timeout_s
    while not bus.has_subscribers(keys.scan):
        if drive is not None and drive.poll() is not None:
            raise ClosedLoopError(f"the drive node exited with code {drive.returncode}")
        if time.monotonic() > deadline:
            raise ClosedLoopError(f"no drive node subscribed to {keys.scan} in {timeout_s} s")
        time.sleep(0.05)


def stop_drive(drive: subprocess.Popen, timeout_s: float = 30.0) -> int:
    """SIGTERM the drive node and wait for it; returns its exit code."""
    if drive.poll() is None:
        drive.terminate()
        try:
            drive.wait(timeout_s)
        except subprocess.TimeoutExpired:
            drive.kill()
            drive.wait()
    return drive.returncode


def publish_step(bus, keys: DriveKeys, robot, seq: int, stamp_s: float) -> None:
    # Odometry first: the node answers a scan with the odometry that arrived before it.
    bus.put(keys.odom, encode_odometry(robot.odometry(seq, stamp_s)))
    bus.put(keys.scan, encode_scan(robot.scan(seq, stamp_s)))


def play_lockstep(
    bus,
    keys: DriveKeys,
    robot,
    tasks: Sequence,
    *,
    command_timeout_s: float = 60.0,
    drive: subprocess.Popen | None = None,
) -> list[dict[str, Any]]:
    """Play each task to its end, one command per scan; returns the episode summaries, with
    `stops` (answers that were safety stops, 0 in a healthy loop) and `path_xy`."""
    commands = bus.subscribe(keys.cmd_vel, capacity=COMMAND_CAPACITY, newest_only=True)
    summaries = []
    seq = 0
    try:
        for task in tasks:
            robot.start(task)
            bus.put(keys.goal, encode_goal(robot.goal()))
            stops = 0
            while True:
                publish_step(bus, keys, robot, seq, time.monotonic())
                cmd = _answer(commands, seq, command_timeout_s, drive)
                seq += 1
                stops += cmd.stop
                if robot.apply(cmd.v_mps, cmd.omega_radps):
                    break
            summaries.append({**robot.summary(), "stops": stops, "path_xy": list(robot.path_xy)})
    finally:
        commands.close()
    return summaries


def _answer(commands, seq: int, timeout_s: float, drive):
    deadline = time.monotonic() + timeout_s
    while True:
        item = commands.recv(0.05)
        if item is not None:
            cmd = decode_command(item[1])
            if cmd.scan_seq == seq:
                return cmd
            continue  # a safety stop of the node's own clock, or an older answer
        if drive is not None and drive.poll() is not None:
            raise ClosedLoopError(f"the drive node exited with code {drive.returncode}")
        if time.monotonic() > deadline:
            raise ClosedLoopError(f"no command for scan {seq} within {timeout_s} s")


def play_realtime(
    bus,
    keys: DriveKeys,
    robot,
    tasks: Sequence,
    n_scans: int,
    rate_hz: float = 10.0,
    settle_s: float = 1.0,
) -> dict[str, Any]:
    """Scans at `rate_hz` for `n_scans` scans (tasks repeat as episodes end), the newest command
    applied at each step; returns latency figures [ms], counts, safety stops by reason and the
    node's last status."""
    commands = bus.subscribe(keys.cmd_vel, capacity=COMMAND_CAPACITY, newest_only=True)
    statuses = bus.subscribe(keys.status, capacity=1, newest_only=True)
    period = 1.0 / rate_hz
    stamps: dict[int, float] = {}
    latencies: list[float] = []
    stop_reasons: collections.Counter[str] = collections.Counter()
    episodes = 0
    v = w = 0.0
    task_cycle = itertools.cycle(tasks)

    def start() -> None:
        robot.start(next(task_cycle))
        bus.put(keys.goal, encode_goal(robot.goal()))

    def drain(until: float) -> None:
        nonlocal v, w
        while True:
            item = commands.try_recv()
            if item is None:
                if time.monotonic() >= until:
                    return
                time.sleep(_POLL_S)
                continue
            received = time.monotonic()
            cmd = decode_command(item[1])
            sent = stamps.pop(cmd.scan_seq, None)
            if sent is not None:
                latencies.append(received - sent)
            if cmd.stop:
                stop_reasons[cmd.reason] += 1
            v, w = cmd.v_mps, cmd.omega_radps

    try:
        start()
        tick = time.monotonic()
        for seq in range(n_scans):
            stamp = time.monotonic()
            stamps[seq] = stamp
            publish_step(bus, keys, robot, seq, stamp)
            tick += period
            drain(max(tick, time.monotonic()))
            if robot.apply(v, w):
                episodes += 1
                v = w = 0.0
                start()
        drain(time.monotonic() + settle_s)
        last_status = statuses.try_recv()
    finally:
        commands.close()
        statuses.close()
    ms = np.asarray(latencies) * 1e3
    return {
        "scans": n_scans,
        "answered": int(ms.size),
        "unanswered": n_scans - int(ms.size),
        "late": int((ms > period * 1e3).sum()),
        "stops": dict(stop_reasons),
        "episodes_ended": episodes,
        "rate_hz": rate_hz,
        "node": None if last_status is None else decode_drive_status(last_status[1]),
        "latency_ms": (
            {
                "p50": float(np.percentile(ms, 50)),
                "p99": float(np.percentile(ms, 99)),
                "max": float(ms.max()),
                "mean": float(ms.mean()),
            }
            if ms.size
            else None
        ),
    }


__all__ = [
    "ClosedLoopError",
    "play_lockstep",
    "play_realtime",
    "spawn_drive",
    "stop_drive",
    "wait_for_drive",
]
