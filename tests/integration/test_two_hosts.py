"""Learner and actor on two "machines" (network namespaces joined by a veth pair), partitioned.

Needs root and `ip netns`; skipped with the reason otherwise. Everything observed goes through
the product's own `dclpp-dist status --json`, run inside the learner's namespace.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from tests import netns
from tests.runtime_helpers import TINY, child_env, learner_args

pytestmark = pytest.mark.slow

RUN_ID = "twohosts"
PORT = 7447


class NsStatus:
    """`dclpp-dist status --json` inside a namespace; keeps the newest object per process."""

    def __init__(self, hosts, endpoint: str):
        self.proc = subprocess.Popen(
            hosts.exec_argv(
                hosts.learner_ns,
                [
                    sys.executable,
                    "-m",
                    "dclpp_dist",
                    "status",
                    "--connect",
                    endpoint,
                    "--run-id",
                    RUN_ID,
                    "--json",
                    "--timeout",
                    "120",
                ],
            ),
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=child_env(),
        )
        self.latest: dict[tuple[str, int], dict] = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                self.latest[(msg["role"], msg["id"])] = msg

    def get(self, role: str, ident: int) -> dict | None:
        with self._lock:
            return self.latest.get((role, ident))

    def wait_for(self, predicate, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self):
                return True
            time.sleep(0.2)
        return False

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait(10)


def spawn_in(hosts, ns: str, args: list[str], log_path):
    with open(log_path, "w") as log:
        return subprocess.Popen(
            hosts.exec_argv(ns, [sys.executable, "-m", "dclpp_dist", *args]),
            stdout=log,
            stderr=subprocess.STDOUT,
            env=child_env(),
        )


def test_learner_and_actor_on_two_hosts_survive_a_10s_partition(tmp_path):
    ok, why = netns.netns_available()
    if not ok:
        pytest.skip(why)
    with netns.two_hosts() as hosts:
        endpoint = hosts.endpoint(PORT)
        common = ["--run-id", RUN_ID, *TINY, "--set", "run.checkpoint_every_env_steps=1000000"]
        learner = spawn_in(
            hosts,
            hosts.learner_ns,
            learner_args(endpoint, tmp_path / "run", *common),
            tmp_path / "learner.log",
        )
        actor = spawn_in(
            hosts,
            hosts.actor_ns,
            ["actor", "--connect", endpoint, "--actors", "1", "--actor-id-base", "3", *common],
            tmp_path / "actor.log",
        )
        status = NsStatus(hosts, endpoint)
        try:

            def training(s):
                lr, ac = s.get("learner", 0), s.get("actor", 3)
                return (
                    lr is not None
                    and ac is not None
                    and lr["actors_alive"] == 1
                    and lr["env_steps"] >= 100
                    and ac["mode"] == "policy"
                )

            assert status.wait_for(training, 180), (tmp_path / "learner.log").read_text()[-2000:]
            before = status.get("learner", 0)["env_steps"]
            hosts.cut()
            time.sleep(10)
            hosts.heal()
            assert learner.poll() is None and actor.poll() is None

            healed_at = time.time()

            def resumed(s):
                lr, ac = s.get("learner", 0), s.get("actor", 3)
                return (
                    lr["env_steps"] >= before + 100
                    and lr["actors_alive"] == 1
                    and ac["time"] > healed_at + 1
                )

            assert status.wait_for(resumed, 90), (
                (tmp_path / "actor.log").read_text()[-2000:]
                + "\n---\n"
                + (tmp_path / "learner.log").read_text()[-2000:]
                + "\n---\n"
                + json.dumps([status.get("learner", 0), status.get("actor", 3)])
            )
            assert learner.poll() is None and actor.poll() is None
            # Stop the actor: its last status carries its final count of transitions sent.
            actor.send_signal(signal.SIGTERM)
            assert actor.wait(60) == 0

            def accounted(s):
                lr, ac = s.get("learner", 0), s.get("actor", 3)
                return lr["env_steps"] + lr["transitions_lost"] == ac["transitions_sent"]

            # Generous: chunks the rate limiter holds (learner behind by more than the UTD
            # buffer) go in only as fast as this loaded box's learner catches up.
            assert status.wait_for(accounted, 120), (
                status.get("learner", 0),
                status.get("actor", 3),
            )
            lr, sent = status.get("learner", 0), status.get("actor", 3)["transitions_sent"]
            print(
                f"partition: sent {sent}, inserted {lr['env_steps']}, "
                f"counted lost {lr['transitions_lost']}"
            )
            assert lr["messages_rejected"] == 0
            learner.send_signal(signal.SIGTERM)
            assert learner.wait(120) == 0
        finally:
            status.close()
            for p in (learner, actor):
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
    assert "Traceback" not in (tmp_path / "learner.log").read_text()
    assert "Traceback" not in (tmp_path / "actor.log").read_text()


def test_an_actor_partitioned_over_the_end_of_the_run_exits_0_after_the_heal(tmp_path):
    """Actor 3 is cut off (longer than Zenoh's 10 s lease, so its link closes) while actor 1,
    on the learner's host, takes the run to its target. The learner stays up (linger, default
    60 s) repeating its end; after the heal actor 3 reconnects, asks `run/finished`, and exits
    0 within 30 s; the learner then leaves before its linger is out."""
    ok, why = netns.netns_available()
    if not ok:
        pytest.skip(why)
    env_steps = 800
    with netns.two_hosts() as hosts:
        endpoint = hosts.endpoint(PORT)
        common = ["--run-id", RUN_ID, *TINY, "--set", "run.checkpoint_every_env_steps=1000000"]
        learner = spawn_in(
            hosts,
            hosts.learner_ns,
            ["learner", "--listen", endpoint, "--run-dir", str(tmp_path / "run")]
            + ["--env-steps", str(env_steps), *common],
            tmp_path / "learner.log",
        )
        near = spawn_in(
            hosts,
            hosts.learner_ns,
            ["actor", "--connect", endpoint, "--actors", "1", "--actor-id-base", "1", *common],
            tmp_path / "near.log",
        )
        far = spawn_in(
            hosts,
            hosts.actor_ns,
            ["actor", "--connect", endpoint, "--actors", "1", "--actor-id-base", "3", *common],
            tmp_path / "far.log",
        )
        status = NsStatus(hosts, endpoint)
        logs = [tmp_path / n for n in ("learner.log", "near.log", "far.log")]
        try:

            def both_collect(s):
                lr, ac = s.get("learner", 0), s.get("actor", 3)
                return lr is not None and ac is not None and lr["actors_alive"] == 2

            assert status.wait_for(both_collect, 180), logs[0].read_text()[-2000:]
            hosts.cut()
            cut_at = time.monotonic()
            deadline = cut_at + 240
            while "staying up" not in logs[0].read_text() and time.monotonic() < deadline:
                assert learner.poll() is None, logs[0].read_text()[-2000:]
                time.sleep(0.5)
            said = logs[0].read_text()
            assert re.search(r"until actor\(s\) (1, )?3 say they heard it", said), said[-2000:]
            assert near.wait(30) == 0, "the actor on the learner's host heard the end at once"
            time.sleep(max(0.0, cut_at + 15 - time.monotonic()))  # past the lease: link closed
            assert far.poll() is None, "the cut-off actor cannot have heard the end"
            hosts.heal()
            healed_at = time.monotonic()
            assert far.wait(30) == 0, logs[2].read_text()[-2000:]
            print(f"cut-off actor exited {time.monotonic() - healed_at:.1f} s after the heal")
            assert learner.wait(60) == 0, logs[0].read_text()[-2000:]
            assert "never said they heard" not in logs[0].read_text()
        finally:
            status.close()
            for p in (learner, near, far):
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
    for path in logs:
        assert "Traceback" not in path.read_text(), path.read_text()[-3000:]
