"""A damaged checkpoint or replay on resume: the previous good pair with one warning, or one
line and exit 2; never a traceback (a crash loop under --auto-resume)."""

import logging

import pytest

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import load_config
from dclpp_dist.learning.checkpoint import checkpoint_name, save_checkpoint
from dclpp_dist.learning.snapshot import save_snapshot
from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.resume import restore_learner
from tests.unit.runtime.test_learner_node import TINY
from tests.unit.test_bad_input import run_cli

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(run_dir):
    extra = ["replay.capacity=20", "replay.prefetch_batches=0", f"run.run_dir={run_dir}"]
    return load_config([], [*TINY, *extra]).checked()


def payload(cfg, learner, env_steps):
    return {
        "variant": cfg.observation.variant,
        "config": cfg.to_dict(),
        "episodes": 0,
        "counters": {"env_steps": env_steps},
        "learner": learner.state_dict(),
    }


def two_checkpoints(run_dir):
    """Rows 0..29 (capacity 20), checkpoint 10; rows 30..34, checkpoint 20."""
    cfg = tiny(run_dir)
    learner, replay = wiring.make_learner(cfg), wiring.make_replay(cfg, run_dir)
    data = synthetic_transitions(35, cfg.observation.variant, seed=1)
    replay.extend(data[:30])
    save_snapshot(run_dir, 10, payload(cfg, learner, 10), replay)
    replay.extend(data[30:])
    save_snapshot(run_dir, 20, payload(cfg, learner, 20), replay)
    return cfg


def truncate(path):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def resume(run_dir, cfg):
    learner, replay = wiring.make_learner(cfg), wiring.make_replay(cfg, run_dir)
    return restore_learner(run_dir, cfg, learner, replay), replay


def warnings(caplog):
    return [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_truncated_newest_checkpoint_resumes_from_the_previous_pair_with_one_warning(
    tmp_path, caplog
):
    cfg = two_checkpoints(tmp_path)
    truncate(tmp_path / "checkpoints" / checkpoint_name(20))
    with caplog.at_level(logging.INFO):
        counters, replay = resume(tmp_path, cfg)
    assert counters["env_steps"] == 10
    # Rows 10..29 at checkpoint 10; 30..34 replaced 10..14 since.
    assert len(replay) == 15
    (warning,) = warnings(caplog)
    assert checkpoint_name(20) in warning and checkpoint_name(10) in warning


def test_every_checkpoint_damaged_stops_with_one_line_and_exit_2(tmp_path):
    two_checkpoints(tmp_path)
    for step in (10, 20):
        truncate(tmp_path / "checkpoints" / checkpoint_name(step))
    r = run_cli(["learner", "--auto-resume", "--run-dir", str(tmp_path)])
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and len(lines) == 1, r.stderr
    assert "no checkpoint loads" in lines[0] and checkpoint_name(10) in lines[0]


def test_a_truncated_fence_resumes_with_an_empty_replay_and_one_warning(tmp_path, caplog):
    cfg = two_checkpoints(tmp_path)
    truncate(tmp_path / "replay" / "fence.json")
    with caplog.at_level(logging.INFO):
        counters, replay = resume(tmp_path, cfg)
    assert counters["env_steps"] == 20 and len(replay) == 0
    (warning,) = warnings(caplog)
    assert "fence.json" in warning and "empty replay" in warning
    # The empty replay goes on; a crash now leaves checkpoint 20 no row to mistake for its own.
    replay.extend(synthetic_transitions(3, cfg.observation.variant, seed=2))
    counters, again = resume(tmp_path, cfg)
    assert len(again) == 0


def test_a_truncated_replay_json_of_an_older_run_resumes_with_an_empty_replay(tmp_path, caplog):
    """The issue's crash loop: a checkpoint without a RingState, TorchRL's JSON truncated."""
    cfg = tiny(tmp_path)
    learner, replay = wiring.make_learner(cfg), wiring.make_replay(cfg, tmp_path)
    replay.extend(synthetic_transitions(25, cfg.observation.variant, seed=1))
    save_checkpoint(tmp_path, 10, payload(cfg, learner, 10))
    replay.dumps(tmp_path / "replay")  # what the learner wrote before RingStates
    truncate(tmp_path / "replay" / "buffer_metadata.json")
    with caplog.at_level(logging.INFO):
        counters, restored = resume(tmp_path, cfg)
    assert counters["env_steps"] == 10 and len(restored) == 0
    (warning,) = warnings(caplog)
    assert "unreadable" in warning
    restored.extend(synthetic_transitions(4, cfg.observation.variant, seed=3))
    assert len(restored) == 4 and restored.sample().batch_size == (16,)


def test_a_run_from_before_ring_states_resumes_its_replay_then_records_one(tmp_path):
    cfg = tiny(tmp_path)
    learner, replay = wiring.make_learner(cfg), wiring.make_replay(cfg, tmp_path)
    replay.extend(synthetic_transitions(25, cfg.observation.variant, seed=1))
    save_checkpoint(tmp_path, 10, payload(cfg, learner, 10))
    replay.dumps(tmp_path / "replay")
    _, restored = resume(tmp_path, cfg)
    assert len(restored) == 20 and (restored[:] == replay[:]).all()
    restored.extend(synthetic_transitions(3, cfg.observation.variant, seed=2))
    save_snapshot(tmp_path, 20, payload(cfg, learner, 20), restored)
    counters, again = resume(tmp_path, cfg)
    assert counters["env_steps"] == 20 and (again[:] == restored[:]).all()
