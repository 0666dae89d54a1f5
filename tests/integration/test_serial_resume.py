"""Serial mode stops and continues: SIGKILL mid-run, then `train --serial --resume`.

Paper-scale serial runs take hours of one core and outlive a session; they must continue from the
newest checkpoint and replay snapshot with the learner's counters and the actor's task stream.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from dclpp_dist.config import load_config
from dclpp_dist.learning.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint
from dclpp_dist.runtime import wiring
from dclpp_dist.sim.env import training_task_seed
from tests.runtime_helpers import SMALL_MODEL, TINY, child_env, spawn_cli

pytestmark = pytest.mark.slow

RUN = [*TINY, "--set", "run.checkpoint_every_env_steps=100", *SMALL_MODEL]


def _wait_for_checkpoint(run_dir, at_least_steps: int, proc, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        newest = latest_checkpoint(run_dir)
        if newest is not None and int(newest.stem.split("_")[1]) >= at_least_steps:
            return
        assert proc.poll() is None, "the serial run exited early"
        time.sleep(0.5)
    raise AssertionError(f"no checkpoint at >= {at_least_steps} env steps in {timeout_s} s")


def _resume_to(run_dir, target: int) -> None:
    """`train --serial --resume RUN_DIR --env-steps TARGET`: exits 0, restoring counters and replay."""
    resumed = subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "train",
            "--serial",
            "--resume",
            str(run_dir),
            "--env-steps",
            str(target),
        ],
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "restored" in resumed.stderr and "transitions of replay" in resumed.stderr


def test_sigkilled_serial_run_resumes_counters_replay_and_task_stream(tmp_path):
    run_dir = tmp_path / "run"
    proc = spawn_cli(
        ["train", "--serial", "--env-steps", "100000", "--run-dir", str(run_dir), *RUN],
        tmp_path / "first.log",
    )
    try:
        _wait_for_checkpoint(run_dir, 300, proc, 240)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # as a session that is stopped at once
        proc.wait(10)
    last = load_checkpoint(latest_checkpoint(run_dir))
    steps_at_kill = last["counters"]["env_steps"]
    episodes_at_kill = last["counters"]["episodes"]
    updates_at_kill = last["learner"]["updates"]
    assert updates_at_kill > 0 and episodes_at_kill > 0

    target = steps_at_kill + 200
    _resume_to(run_dir, target)
    final = load_checkpoint(latest_checkpoint(run_dir))
    assert final["env_steps"] == target
    # The learner went on counting: UTD 1 over the whole run (within the UTD error buffer), not
    # over the resumed part only.
    buffer = final["config"]["replay"]["utd_error_buffer_updates"]
    assert abs(final["learner"]["updates"] - target) <= buffer
    assert final["learner"]["updates"] > target - steps_at_kill
    assert final["counters"]["episodes"] > episodes_at_kill
    assert len(list_checkpoints(run_dir)) >= 5


def test_sigterm_stops_a_serial_run_with_a_final_checkpoint_that_resume_continues(tmp_path):
    # launch/science/stop.sh relies on this: no env step is lost when a session ends.
    run_dir = tmp_path / "run"
    log = tmp_path / "first.log"
    proc = spawn_cli(
        ["train", "--serial", "--env-steps", "100000", "--run-dir", str(run_dir), *RUN], log
    )
    try:
        _wait_for_checkpoint(run_dir, 200, proc, 240)
        time.sleep(2.0)  # off the 100-step grid
        os.killpg(proc.pid, signal.SIGTERM)
        assert proc.wait(120) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert "serial run stopped by SIGTERM" in log.read_text()
    final = load_checkpoint(latest_checkpoint(run_dir))
    steps = final["counters"]["env_steps"]
    assert final["env_steps"] == steps  # the final checkpoint is where the run stood
    assert (run_dir / "replay").is_dir()
    target = steps + 100
    _resume_to(run_dir, target)
    assert load_checkpoint(latest_checkpoint(run_dir))["env_steps"] == target


def test_resumed_actor_plays_the_next_tasks_of_its_stream(tmp_path):
    cfg = load_config([], ["scenario.n_obstacles=2", "scenario.n_obstacles_consider_robot=1"])
    actor = wiring.make_actor(cfg, actor_id=0, first_episode=7)
    # The constructor reset the env once: that episode is number 7 of actor 0's stream.
    assert actor.env.episode_summary()["task_seed"] == training_task_seed(cfg.run.seed, 0, 7)
    assert actor.env.episode_index == 8


def test_serial_resume_of_a_missing_run_is_one_line(tmp_path):
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "train",
            "--serial",
            "--resume",
            str(tmp_path / "nope"),
        ],
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 2
    assert len(result.stderr.strip().splitlines()) == 1 and "no such run directory" in result.stderr
