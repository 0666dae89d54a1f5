"""Faults injected for real: SIGKILLed actors (ten times) and a SIGKILLed learner that resumes."""

from __future__ import annotations

import json
import os
import signal
import time

import pytest

from dclpp_dist.learning.checkpoint import latest_checkpoint, load_checkpoint
from tests.runtime_helpers import TINY, StatusWatcher, kill_group, learner_args, spawn_cli

pytestmark = pytest.mark.slow


def both_actors_on_policy(w: StatusWatcher) -> bool:
    actors = w.actors(fresh_s=2.5)
    return (
        w.learner is not None
        and w.learner["actors_alive"] == 2
        and len(actors) == 2
        and all(a["policy_version"] >= 0 and a["env_steps"] > 0 for a in actors)
    )


def test_ten_actor_kills_never_stall_the_learner(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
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
            "crash",
            "--listen",
            endpoint,
            *TINY,
            "--set",
            "run.checkpoint_every_env_steps=1000000",
        ],
        tmp_path / "train.log",
    )
    w = StatusWatcher(endpoint, "crash")
    try:
        assert w.wait_for(both_actors_on_policy, 150), json.dumps(w.latest)[-2000:]
        for kill in range(10):
            victim = w.actors()[kill % 2]
            updates_before = w.learner["updates"]
            os.kill(victim["pid"], signal.SIGKILL)
            assert w.wait_for(lambda w: w.learner["actors_alive"] < 2, 15), (
                f"kill {kill}: the learner did not notice within 15 s"
            )  # ~10 ms when idle

            def recovered(w, old_pid=victim["pid"], actor_id=victim["id"]):
                fresh = [a for a in w.actors(fresh_s=2.0) if a["id"] == actor_id]
                return (
                    w.learner["actors_alive"] == 2
                    and bool(fresh)
                    and fresh[0]["pid"] != old_pid
                    and fresh[0]["policy_version"] >= 0
                )

            # A restart is a fresh spawn (imports torch, IR-SIM, Zenoh): 10-17 s on an idle
            # 2-core box, more on a loaded one.
            assert w.wait_for(recovered, 90), (
                f"kill {kill}: actor {victim['id']} not back\n"
                + (tmp_path / "train.log").read_text()[-3000:]
            )
            assert w.learner["updates"] > updates_before, f"kill {kill}: learner stalled"
        assert w.wait_for(lambda w: w.learner.get("actor_restarts", 0) >= 10, 10)
        assert proc.poll() is None
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=120) == 0
    finally:
        w.close()
        kill_group(proc)
    log = (tmp_path / "train.log").read_text()
    assert log.count("restarted (restart #") >= 10


def test_killed_learner_resumes_and_remote_actor_reconnects(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    common = ["--run-id", "resume", *TINY, "--set", "run.checkpoint_every_env_steps=150"]
    learner = spawn_cli(
        learner_args(endpoint, run_dir, *common),
        tmp_path / "learner1.log",
    )
    actor = spawn_cli(
        ["actor", "--connect", endpoint, "--actors", "1", *common], tmp_path / "actor.log"
    )
    w = StatusWatcher(endpoint, "resume")
    learner2 = None
    try:

        def ahead_of_checkpoint(w):
            path = latest_checkpoint(run_dir)
            actors = w.actors(fresh_s=2.0)
            if path is None or w.learner is None or w.learner["env_steps"] < 300 or not actors:
                return False
            # The actor holds weights newer than anything a resume can restore.
            return actors[0]["policy_version"] > load_checkpoint(path)["policy_version"] + 2

        assert w.wait_for(ahead_of_checkpoint, 240), (tmp_path / "learner1.log").read_text()[-2000:]
        os.killpg(learner.pid, signal.SIGKILL)
        learner.wait(10)
        held_version = w.actors()[0]["policy_version"]
        old_epoch = w.learner["policy_epoch"]
        saved = load_checkpoint(latest_checkpoint(run_dir))
        saved_updates = saved["learner"]["updates"]
        assert held_version > saved["policy_version"]
        w.latest.clear()
        learner2 = spawn_cli(
            ["learner", "--listen", endpoint, "--resume", str(run_dir)], tmp_path / "learner2.log"
        )
        assert w.wait_for(
            lambda w: w.learner is not None and w.learner["pid"] == learner2.pid, 180
        ), (tmp_path / "learner2.log").read_text()[-3000:]
        first_status = time.monotonic()
        assert w.learner["policy_epoch"] > old_epoch
        lags = []

        def adopted(w):
            m = w.learner
            lags.append(m["policy_lag_mean"])
            actors = [a for a in w.actors(fresh_s=1.5) if a["time"] > m["time"] - 1.0]
            return bool(actors) and all(
                a["policy_epoch"] == m["policy_epoch"]
                and abs(a["policy_version"] - m["policy_version"]) <= 1
                for a in actors
            )

        # Contract: within 10 s of the resumed learner's first status, actors act with its weights.
        assert w.wait_for(adopted, 10), (w.learner, w.actors(), held_version)
        assert time.monotonic() - first_status <= 12

        def resumed_and_flowing(w):
            m = w.learner
            lags.append(m["policy_lag_mean"])
            return (
                m is not None
                and m["pid"] == learner2.pid
                and m["actors_alive"] == 1
                and m["env_steps"] > saved["env_steps"] + 50
                and m["updates"] > saved_updates
            )

        assert w.wait_for(resumed_and_flowing, 180), (tmp_path / "learner2.log").read_text()[-3000:]
        m = w.learner
        assert m["replay_size"] >= saved["env_steps"]
        assert min(lags) >= 0, "policy lag went negative after the resume"
        assert m["policy_lag_mean"] >= 0
        assert actor.poll() is None, "the remote actor died while the learner was down"
        assert learner2.poll() is None
        learner2.send_signal(signal.SIGTERM)
        assert learner2.wait(timeout=120) == 0
        final = load_checkpoint(latest_checkpoint(run_dir))
        assert final["env_steps"] > saved["env_steps"]
        assert final["counters"]["warm_start_done"] is True
    finally:
        w.close()
        for p in (learner, actor, learner2):
            if p is not None:
                kill_group(p)
    assert "Traceback" not in (tmp_path / "learner2.log").read_text()
