"""`dclpp-dist status` as a subprocess against a fake run: a Zenoh peer publishing statuses."""

import json
import subprocess
import sys
import threading
import time

import pytest

from dclpp_dist.commands.status import StatusBoard
from dclpp_dist.runtime.status import (
    ACTOR_FIELDS,
    LEARNER_FIELDS,
    StatusPublisherState,
    encode_status,
)
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.zenoh_bus import ZenohBus

RUN = "stest"
K = Keys(RUN)
CLI = ("-m", "dclpp_dist")


def learner_fields(i):
    return dict(
        updates=10 * i,
        updates_per_s=5.0,
        env_steps=100 * i,
        transitions_per_s=50.0,
        replay_size=100 * i,
        policy_version=i,
        actors_alive=2,
        transitions_lost=0,
        messages_rejected=0,
        utd_ratio=0.1,
        policy_lag_mean=0.5,
    )


def actor_fields(i):
    return dict(
        env_steps=50 * i,
        env_steps_per_s=25.0,
        episodes=i,
        policy_version=i,
        transitions_sent=50 * i,
        mode="policy",
    )


class FakeRun:
    """A peer on `endpoint` publishing status for the learner (optional) and actors 0..n-1."""

    def __init__(self, endpoint, learner=True, actors=2, period_s=0.2):
        self.bus = ZenohBus.open("peer", listen=[endpoint])
        self.states = ([StatusPublisherState(RUN, "learner", 0)] if learner else []) + [
            StatusPublisherState(RUN, "actor", a) for a in range(actors)
        ]
        self.period_s = period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._publish, daemon=True)
        self._thread.start()

    def _publish(self):
        i = 0
        while not self._stop.wait(self.period_s) and i < 10_000:
            i += 1
            for st in self.states:
                fields = learner_fields(i) if st.role == "learner" else actor_fields(i)
                self.bus.put_latest(K.status(st.role, st.id), encode_status(st.message(**fields)))
            self.bus.put_latest(K.status("actor", 99), b"not json")  # ignored by status

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        self.bus.close()


@pytest.fixture
def endpoint(free_port):
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def fake_run(endpoint):
    runs = []

    def make(**kwargs):
        runs.append(FakeRun(endpoint, **kwargs))
        return runs[-1]

    yield make
    for run in runs:
        run.close()


def status_cli(*args, timeout_s=30):
    started = time.monotonic()
    r = subprocess.run(
        [sys.executable, *CLI, "status", *args], capture_output=True, text=True, timeout=timeout_s
    )
    return r, time.monotonic() - started


def test_once_json_prints_every_process(endpoint, fake_run):
    fake_run()
    r, _ = status_cli("--connect", endpoint, "--run-id", RUN, "--once", "--json")
    assert r.returncode == 0, r.stderr
    rows = [json.loads(line) for line in r.stdout.splitlines()]
    assert [(m["role"], m["id"]) for m in rows] == [("learner", 0), ("actor", 0), ("actor", 1)]
    learner, actor = rows[0], rows[1]
    assert all(f in learner for f in LEARNER_FIELDS) and learner["run_id"] == RUN
    assert all(f in actor for f in ACTOR_FIELDS) and actor["mode"] == "policy"
    assert learner["updates"] == 10 * learner["policy_version"]


def test_once_table(endpoint, fake_run):
    fake_run()
    r, _ = status_cli("--connect", endpoint, "--run-id", RUN, "--once")
    assert r.returncode == 0, r.stderr
    assert f"run {RUN} at {endpoint}" in r.stdout
    assert "learner " in r.stdout and "actors_alive 2" in r.stdout
    assert "total: 2 actors" in r.stdout
    assert "\x1b[" not in r.stdout  # no screen clearing when stdout is not a terminal


def test_no_learner_exits_2_after_the_timeout(endpoint, fake_run):
    fake_run(learner=False, actors=1)
    r, elapsed = status_cli(
        "--connect", endpoint, "--run-id", RUN, "--once", "--json", "--timeout", "2"
    )
    assert r.returncode == 2
    assert f"no learner status from run {RUN} at {endpoint} within 2 s" in r.stderr
    assert [json.loads(line)["role"] for line in r.stdout.splitlines()] == ["actor"]
    assert elapsed < 15


def test_silent_peer_exits_2_with_one_line(endpoint, fake_run):
    fake_run(learner=False, actors=0)
    r, elapsed = status_cli("--connect", endpoint, "--run-id", RUN, "--once", "--timeout", "1.5")
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip() == (
        f"dclpp-dist: error: no status from run {RUN} at {endpoint} within 1.5 s"
    )
    assert elapsed < 15


def test_nobody_listening_exits_2_within_the_timeout(endpoint):
    r, elapsed = status_cli("--connect", endpoint, "--run-id", RUN, "--once", "--timeout", "1.5")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr
    assert f"no status from run {RUN} at {endpoint} within 1.5 s (cannot connect" in lines[0]
    assert elapsed < 15


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--run-id", "bad/id"], "--run-id"),
        (["--connect", "nonsense"], "bad connect endpoint"),
        (["--timeout", "0"], "expected seconds > 0"),
    ],
)
def test_bad_arguments_are_one_line_errors(args, fragment):
    r, _ = status_cli("--once", *args)
    assert r.returncode == 2 and fragment in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_board_keeps_only_valid_statuses_of_its_run():
    board = StatusBoard(K)
    learner = StatusPublisherState(RUN, "learner", 0).message(**learner_fields(1))
    actor = StatusPublisherState(RUN, "actor", 3).message(**actor_fields(1))
    assert board.add(K.status("learner", 0), encode_status(learner)) == learner
    assert board.add(K.status("actor", 3), encode_status(actor)) == actor
    assert board.add(K.status("actor", 4), encode_status(actor)) is None  # key and id differ
    assert board.add(Keys("other").status("actor", 3), encode_status(actor)) is None
    other_run = StatusPublisherState("other", "actor", 5).message(**actor_fields(1))
    assert board.add(K.status("actor", 5), encode_status(other_run)) is None
    assert board.add(K.status("actor", 6), b"\xff") is None
    assert board.ignored == 4 and board.has_learner()
    assert [m["role"] for m in board.ordered()] == ["learner", "actor"]


def test_live_json_streams_until_interrupted(endpoint, fake_run):
    import signal

    fake_run(actors=1)
    proc = subprocess.Popen(
        [sys.executable, *CLI, "status", "--connect", endpoint, "--run-id", RUN, "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        learner_versions = []
        deadline = time.monotonic() + 20
        while len(learner_versions) < 3 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if not line:
                break
            message = json.loads(line)
            if message["role"] == "learner":
                learner_versions.append(message["policy_version"])
        assert len(learner_versions) == 3 and learner_versions == sorted(learner_versions)
        proc.send_signal(signal.SIGINT)
        # Keep reading: a stream nobody drains fills the pipe, and its last flush never ends.
        proc.communicate(timeout=60)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
