"""`replay.device_storage`: the replay in the learner's device memory (tested on device cpu)."""

import math

import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import ModelConfig, ReplayConfig, SACConfig, load_config
from dclpp_dist.learning.learner import Learner
from dclpp_dist.learning.replay import drain_prefetch, make_replay
from dclpp_dist.learning.replay_store import persist_replay, restore_replay

DEVICE_CFG = ReplayConfig(capacity=40, device_storage=True)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_switch_is_off_by_default():
    assert ReplayConfig().device_storage is False
    assert load_config([], []).checked().replay.device_storage is False


def test_device_replay_keeps_no_files_and_samples_on_its_device(tmp_path):
    rb = make_replay(DEVICE_CFG, tmp_path / "replay", batch_size=8, device="cpu")
    data = synthetic_transitions(50, "g2", seed=1)  # wraps the 40-slot ring
    rb.extend(data[:30])
    rb.extend(data[30:])
    assert len(rb) == 40
    assert not (tmp_path / "replay").exists()
    stored = rb[:]
    # Slots 0-9 were overwritten by transitions 40-49, slots 10-39 hold 10-39.
    assert torch.equal(stored["points"][:10], data["points"][40:])
    assert torch.equal(stored["next", "reward"][10:], data["next", "reward"][10:40])
    batch = rb.sample()
    assert batch.batch_size == (8,) and batch.device == torch.device("cpu")
    assert batch["next", "terminated"].dtype == torch.bool


def test_memmap_replay_is_still_the_default_storage(tmp_path):
    rb = make_replay(ReplayConfig(capacity=40), tmp_path / "replay", batch_size=8, device="cpu")
    rb.extend(synthetic_transitions(10, "b0"))
    assert any((tmp_path / "replay" / "storage").rglob("*.memmap"))


def test_device_replay_saves_and_restores_contents_and_cursor(tmp_path):
    rb = make_replay(DEVICE_CFG, tmp_path / "a", batch_size=8, device="cpu")
    rb.extend(synthetic_transitions(45, "b0", seed=2))
    persist_replay(rb, tmp_path / "a")
    rb.extend(synthetic_transitions(7, "b0", seed=4))  # the next persist copies only these
    state = persist_replay(rb, tmp_path / "a")
    restored = make_replay(DEVICE_CFG, tmp_path / "a", batch_size=8, device="cpu")
    assert restore_replay(restored, tmp_path / "a", state) == (state, False)
    assert (restored[:] == rb[:]).all()
    more = synthetic_transitions(5, "b0", seed=3)
    rb.extend(more)
    restored.extend(more)
    assert (restored[:] == rb[:]).all()


def test_learner_trains_from_a_device_replay_with_prefetch(tmp_path):
    cfg = ReplayConfig(capacity=300, device_storage=True, prefetch_batches=2)
    rb = make_replay(cfg, tmp_path / "replay", batch_size=16, device="cpu")
    rb.extend(synthetic_transitions(300, "f1"))
    learner = Learner(
        ModelConfig(encoder_channels=(8,), hidden_width=16, n_hidden_layers=1),
        SACConfig(batch_size=16),
        "f1",
    )
    for _ in range(5):
        learner.update(rb.sample())
    drain_prefetch(rb)
    assert math.isfinite(learner.last_metrics()["loss_qvalue"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_device_replay_samples_on_the_gpu_and_feeds_graph_updates(tmp_path):
    import dataclasses

    cfg = ReplayConfig(capacity=2000, device_storage=True, prefetch_batches=2)
    rb = make_replay(cfg, tmp_path / "replay", batch_size=100, device="cuda")
    rb.extend(synthetic_transitions(2000, "b0"))
    assert rb.sample()["points"].is_cuda
    learner = Learner(
        ModelConfig(), dataclasses.replace(SACConfig(), cudagraphs=True), "b0", device="cuda"
    )
    learner.before_capture = lambda: drain_prefetch(rb)
    for _ in range(learner.warmup_updates + 2):
        learner.update(rb.sample())
    assert learner.captured
    for _ in range(10):
        learner.update(rb.sample())
    drain_prefetch(rb)
    assert math.isfinite(learner.last_metrics()["loss_qvalue"])
