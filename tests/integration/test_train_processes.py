"""`dclpp-dist train` as real processes over loopback: learner + 2 actors, status, Ctrl-C."""

from __future__ import annotations

import json
import signal

import pytest

from dclpp_dist.runtime.status import ACTOR_FIELDS, COMMON_FIELDS, LEARNER_FIELDS
from tests.runtime_helpers import TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow


def progressed(w: StatusWatcher) -> bool:
    learner, actors = w.learner, w.actors()
    return bool(
        learner
        and learner["updates"] > 20
        and learner["policy_version"] >= 2
        and learner["actors_alive"] == 2
        and len(actors) == 2
        and all(a["policy_version"] >= 1 and a["mode"] == "policy" for a in actors)
    )


def test_learner_and_two_actors_train_report_status_and_stop_cleanly(tmp_path, free_port):
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = spawn_cli(
        [
            "train",
            "--actors",
            "2",
            "--env-steps",
            "1000000",
            "--run-dir",
            str(tmp_path / "run"),
            "--run-id",
            "itest",
            "--listen",
            endpoint,
            *TINY,
        ],
        tmp_path / "train.log",
    )
    watcher = StatusWatcher(endpoint, "itest")
    try:
        assert watcher.wait_for(progressed, timeout_s=150), json.dumps(watcher.latest)[-3000:]
        assert not watcher.invalid
        for msg in watcher.latest.values():
            fields = COMMON_FIELDS + (LEARNER_FIELDS if msg["role"] == "learner" else ACTOR_FIELDS)
            assert all(f in msg for f in fields)
            assert msg["run_id"] == "itest" and msg["schema"] == 1
        learner = watcher.learner
        assert learner["env_steps"] > 0 and learner["replay_size"] > 0
        assert learner["transitions_lost"] == 0 and learner["messages_rejected"] == 0
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=120) == 0
    finally:
        watcher.close()
        kill_group(proc)
    text = (tmp_path / "train.log").read_text()
    assert "Traceback" not in text, text[-3000:]
    assert list((tmp_path / "run" / "checkpoints").glob("step_*.pt")), text[-2000:]
