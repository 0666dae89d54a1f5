"""Shared by the integration tests that run real dclpp-dist processes over loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

from dclpp_dist.runtime.status import decode_status
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus

TINY = [
    "--set",
    "scenario.n_obstacles=4",
    "--set",
    "scenario.n_obstacles_consider_robot=2",
    "--set",
    "scenario.max_steps=40",
    "--set",
    "run.warmup_episodes=2",
    "--set",
    "replay.capacity=20000",
    "--set",
    "transport.chunk_transitions=10",
    "--set",
    "transport.weights_every_updates=10",
    "--set",
    "transport.weights_every_s=1",
]
"""A small scenario and fast cadence: warm start over in seconds, weights every second. Eq. 5
keeps the default 1 cm floor: these runs test the runtime on what a user runs."""

SMALL_MODEL = [
    "--set",
    "model.encoder_channels=[16]",
    "--set",
    "model.hidden_width=32",
    "--set",
    "model.n_hidden_layers=1",
    "--set",
    "sac.batch_size=32",
]
"""A small learner: at UTD 1 collection waits for updates, and the paper's networks make ~2
updates/s on a loaded 2-core box (one actor saw only 2 episodes in 240 s, a soak's learner none
in 90 s)."""


def child_env() -> dict:
    return dict(os.environ, MPLBACKEND="Agg", OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")


def wait_until(predicate: Callable[[], object], timeout_s: float, step_s: float = 0.01) -> bool:
    """Whether `predicate()` became true within `timeout_s` (checked every `step_s`)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return bool(predicate())


def spawn_cli(args: list[str], log_path: Path, prefix: list[str] = ()) -> subprocess.Popen:
    """`python -m dclpp_dist ARGS` in its own process group, output to `log_path`."""
    log = open(log_path, "w")
    try:
        return subprocess.Popen(
            [*prefix, sys.executable, "-m", "dclpp_dist", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=child_env(),
            start_new_session=True,
        )
    finally:
        log.close()


def learner_args(endpoint: str, run_dir: Path, *rest: str, env_steps: int = 1_000_000) -> list[str]:
    """`dclpp-dist learner` arguments: listening on `endpoint`, its run in `run_dir`, training
    to `env_steps` (by default more than any test runs), then `rest`."""
    return [
        "learner",
        "--listen",
        endpoint,
        "--run-dir",
        str(run_dir),
        "--env-steps",
        str(env_steps),
        *rest,
    ]


def make_learner_node(cfg, bus, run_dir: Path, learner=None, **node_kw):
    """A `LearnerNode` of `cfg` on `bus` with its run in `run_dir`: the wiring's replay, limiter
    and (unless given) learner; `node_kw` go to the node."""
    from dclpp_dist.runtime import wiring
    from dclpp_dist.runtime.learner_node import LearnerNode

    return LearnerNode(
        cfg,
        bus,
        learner if learner is not None else wiring.make_learner(cfg),
        wiring.make_replay(cfg, run_dir),
        wiring.make_limiter(cfg),
        run_dir,
        **node_kw,
    )


def kill_group(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(10)


class StatusWatcher:
    """A Zenoh client that keeps the newest status object of every process of a run."""

    def __init__(self, endpoint: str, run_id: str, zenoh_config: str | None = None):
        self.keys = Keys(run_id)
        self.bus = ZenohBus.open(
            "client", connect=[endpoint], config_file=zenoh_config, connect_timeout_ms=60_000
        )
        self.sub = self.bus.subscribe(self.keys.status_all(), capacity=64, newest_only=True)
        self.latest: dict[str, dict] = {}
        self.invalid: list[bytes] = []

    def pump(self, seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            item = self.sub.recv(min(0.2, max(0.01, deadline - time.monotonic())))
            if item is not None:
                msg = decode_status(item[1])
                if msg is None:
                    self.invalid.append(item[1])
                else:
                    self.latest[item[0]] = msg

    def wait_for(self, predicate: Callable[[StatusWatcher], bool], timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.pump(0.2)
            if predicate(self):
                return True
        return False

    @property
    def learner(self) -> dict | None:
        found = [m for m in self.latest.values() if m["role"] == "learner"]
        return found[0] if found else None

    def actors(self, fresh_s: float = 3.0) -> list[dict]:
        now = time.time()
        return sorted(
            (m for m in self.latest.values() if m["role"] == "actor" and now - m["time"] < fresh_s),
            key=lambda m: m["id"],
        )

    def close(self) -> None:
        self.bus.close()
