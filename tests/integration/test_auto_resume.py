"""`learner --auto-resume` for real: the first start begins a run, a restart with the very same
command continues it (what a restart policy or `compose down` + `up` does)."""

from __future__ import annotations

import signal

import pytest

from dclpp_dist.learning.checkpoint import latest_checkpoint, load_checkpoint
from tests.runtime_helpers import TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow


def test_the_same_command_starts_then_continues_a_run(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    common = ["--run-id", "auto", *TINY, "--set", "run.checkpoint_every_env_steps=150"]
    learner_argv = [
        "learner",
        "--auto-resume",
        "--listen",
        endpoint,
        "--run-dir",
        str(run_dir),
        "--env-steps",
        "1000000",
        *common,
    ]
    learner = spawn_cli(learner_argv, tmp_path / "learner1.log")
    actor = spawn_cli(
        ["actor", "--connect", endpoint, "--actors", "1", *common], tmp_path / "actor.log"
    )
    w = StatusWatcher(endpoint, "auto")
    learner2 = None
    try:
        assert w.wait_for(
            lambda w: (
                w.learner is not None
                and w.learner["updates"] > 0
                and latest_checkpoint(run_dir) is not None
            ),
            240,
        ), (tmp_path / "learner1.log").read_text()[-2000:]
        learner.send_signal(signal.SIGTERM)
        assert learner.wait(timeout=120) == 0
        saved = load_checkpoint(latest_checkpoint(run_dir))
        saved_updates = saved["learner"]["updates"]
        assert saved_updates > 0
        w.latest.clear()
        learner2 = spawn_cli(learner_argv, tmp_path / "learner2.log")

        def continued(w):
            m = w.learner
            return m is not None and m["pid"] == learner2.pid and m["updates"] > saved_updates

        assert w.wait_for(continued, 180), (tmp_path / "learner2.log").read_text()[-3000:]
        first = [m for m in w.latest.values() if m["role"] == "learner"][0]
        assert first["env_steps"] >= saved["env_steps"]
        learner2.send_signal(signal.SIGTERM)
        assert learner2.wait(timeout=120) == 0
    finally:
        w.close()
        for p in (learner, actor, learner2):
            if p is not None:
                kill_group(p)
    log1 = (tmp_path / "learner1.log").read_text()
    log2 = (tmp_path / "learner2.log").read_text()
    assert "holds no checkpoint, starting a new run" in log1
    assert "--auto-resume: continuing the run in" in log2
    assert "Traceback" not in log1 + log2
