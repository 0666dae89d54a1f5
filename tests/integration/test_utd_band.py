"""Distributed `train` keeps the serial protocol: at every checkpoint
|updates - ratio x env_steps| <= replay.utd_error_buffer_updates, actors really pause and resume,
and the run ends by itself with exit 0."""

from __future__ import annotations

import pytest

from dclpp_dist.learning.checkpoint import list_checkpoints, load_checkpoint
from tests.runtime_helpers import SMALL_MODEL, TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow

BUFFER = 40
UTD_RATIO = 4
"""Four updates per env step: two actors outrun the learner on any CPU (a small model at UTD 1
kept up on CI's faster machine, and no actor ever paused before the end)."""
IN_FLIGHT = 2 * 10 * 2
"""Transitions in flight when a pause takes effect: 2 actors x 10 per chunk, twice."""


def test_train_holds_the_utd_buffer_at_every_checkpoint_and_pauses_actors(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    proc = spawn_cli(
        [
            "train",
            "--actors",
            "2",
            "--env-steps",
            "1200",
            "--run-dir",
            str(run_dir),
            "--run-id",
            "band",
            "--listen",
            endpoint,
            *TINY,
            *SMALL_MODEL,
            "--set",
            "run.checkpoint_every_env_steps=300",
            "--set",
            f"replay.utd_error_buffer_updates={BUFFER}",
            "--set",
            f"sac.utd_ratio={UTD_RATIO}",
        ],
        tmp_path / "train.log",
    )
    w = StatusWatcher(endpoint, "band")
    paused_at_steps: dict[int, int] = {}
    resumed_after_pause: set[int] = set()
    lags: list[float] = []
    try:
        while proc.poll() is None:
            w.pump(0.3)
            for a in w.actors(fresh_s=2.0):
                if a["paused"]:
                    paused_at_steps.setdefault(a["id"], a["env_steps"])
                elif a["env_steps"] > paused_at_steps.get(a["id"], a["env_steps"]):
                    resumed_after_pause.add(a["id"])
            if w.learner is not None and w.learner["env_steps"] >= 32:
                lags.append(w.learner["utd_lag_updates"])
            if len(lags) > 3000:
                break
        assert proc.wait(timeout=300) == 0
    finally:
        w.close()
        kill_group(proc)
    log = (tmp_path / "train.log").read_text()
    assert "Traceback" not in log, log[-3000:]
    gaps = {}
    for path in list_checkpoints(run_dir):
        data = load_checkpoint(path)
        gaps[path.name] = data["learner"]["updates"] - UTD_RATIO * data["counters"]["env_steps"]
    assert len(gaps) >= 4, (gaps, log[-2000:])
    assert all(abs(g) <= BUFFER for g in gaps.values()), gaps
    final = load_checkpoint(list_checkpoints(run_dir)[-1])
    assert final["counters"]["env_steps"] >= 1200
    # Never ahead of the target by more than the buffer; behind by at most the buffer plus
    # the updates owed for the transitions in flight when the pause took effect.
    assert lags and min(lags) >= -BUFFER, min(lags)
    assert max(lags) <= BUFFER + UTD_RATIO * IN_FLIGHT, max(lags)
    assert paused_at_steps and resumed_after_pause, (paused_at_steps, resumed_after_pause)
