"""Distributed `train` keeps the serial protocol: at every checkpoint
|updates - ratio x env_steps| <= replay.utd_error_buffer_updates, actors really pause and resume,
and the run ends by itself with exit 0."""

from __future__ import annotations

import pytest

from dclpp_dist.checkpoint import list_checkpoints, load_checkpoint
from tests.runtime_helpers import SMALL_MODEL, TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow

BUFFER = 40


def test_train_holds_the_utd_buffer_at_every_checkpoint_and_pauses_actors(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = tmp_path / "run"
    proc = spawn_cli(["train", "--actors", "2", "--env-steps", "1200", "--run-dir", str(run_dir),
                      "--run-id", "band", "--listen", endpoint, *TINY, *SMALL_MODEL,
                      "--set", "run.checkpoint_every_env_steps=300",
                      "--set", f"replay.utd_error_buffer_updates={BUFFER}"],
                     tmp_path / "train.log")
    w = StatusWatcher(endpoint, "band")
    paused_seen: set[int] = set()
    resumed_after_pause: set[int] = set()
    lags: list[float] = []
    try:
        while proc.poll() is None:
            w.pump(0.3)
            for a in w.actors(fresh_s=2.0):
                if a["paused"]:
                    paused_seen.add(a["id"])
                elif a["id"] in paused_seen and a["env_steps"] > 0:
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
        gaps[path.name] = data["learner"]["updates"] - data["counters"]["env_steps"]
    assert len(gaps) >= 4, (gaps, log[-2000:])
    assert all(abs(g) <= BUFFER for g in gaps.values()), gaps
    final = load_checkpoint(list_checkpoints(run_dir)[-1])
    assert final["counters"]["env_steps"] >= 1200
    # Never ahead of the target by more than the buffer; behind by at most the buffer plus
    # the chunks in flight when the pause took effect (2 actors x 10 transitions, twice).
    assert lags and min(lags) >= -BUFFER and max(lags) <= BUFFER + 40, (min(lags), max(lags))
    assert paused_seen and resumed_after_pause, (paused_seen, resumed_after_pause)
