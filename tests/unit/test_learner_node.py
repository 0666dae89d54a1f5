"""Learner node: updates without a host sync, metrics read only when they are logged."""

import math

import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import load_config
from dclpp_dist.launch import wiring
from dclpp_dist.launch.learner_node import LOG_EVERY_UPDATES, LearnerNode
from dclpp_dist.learner import Learner
from dclpp_dist.transport.local_bus import LocalBus

TINY = ["model.encoder_channels=[8]", "model.hidden_width=16", "model.n_hidden_layers=1",
        "sac.batch_size=16", "replay.capacity=1000", "run.checkpoint_every_env_steps=1000000",
        "run.env_steps=1000000"]


class CountingLearner(Learner):
    """A real learner that counts how often its metrics are read (a host sync on CUDA)."""

    metric_reads = 0

    def last_metrics(self):
        self.metric_reads += 1
        return super().last_metrics()


class ScalarRecorder:
    def __init__(self) -> None:
        self.logged: list[tuple[str, float, int]] = []

    def log_scalar(self, name, value, step):
        self.logged.append((name, value, step))


@pytest.fixture(autouse=True)
def _one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_poll_updates_without_reading_metrics_between_logs(tmp_path):
    cfg = load_config([], TINY).checked()
    torch.manual_seed(0)
    learner = CountingLearner(cfg.model, cfg.sac, cfg.observation.variant)
    bus = LocalBus()
    recorder = ScalarRecorder()
    node = LearnerNode(cfg, bus, learner, wiring.make_replay(cfg, tmp_path), wiring.make_limiter(cfg),
                       tmp_path, scalar_logger=recorder)
    try:
        node.replay.extend(synthetic_transitions(250, cfg.observation.variant))
        node.env_steps = 250  # as if the transitions had arrived from actors
        while learner.updates < 2 * LOG_EVERY_UPDATES + 5:
            assert node.poll()
        # One read per logging round, none per update.
        assert learner.metric_reads == 2
        steps = sorted({step for _, _, step in recorder.logged})
        assert steps == [LOG_EVERY_UPDATES, 2 * LOG_EVERY_UPDATES]
        names = {name for name, _, _ in recorder.logged}
        assert {"loss_actor", "loss_qvalue", "q1_mean", "updates"} <= names
        assert all(math.isfinite(v) for _, v, _ in recorder.logged)
        latest = node.last_metrics  # read on demand: the latest update's, not the last logged
        assert latest["updates"] == learner.updates
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def _node_with_data(tmp_path, overrides=()):
    cfg = load_config([], [*TINY, *overrides]).checked()
    torch.manual_seed(0)
    learner = Learner(cfg.model, cfg.sac, cfg.observation.variant)
    bus = LocalBus()
    node = LearnerNode(cfg, bus, learner, wiring.make_replay(cfg, tmp_path),
                       wiring.make_limiter(cfg), tmp_path, scalar_logger=ScalarRecorder())
    node.replay.extend(synthetic_transitions(250, cfg.observation.variant))
    node.env_steps = 250
    return node, bus


def _poison(learner):
    alpha = learner.critic.encoders[0].encoding.alpha
    learner.critic_optim.state[alpha]["exp_avg_sq"].fill_(float("inf"))


def test_nonfinite_optimiser_state_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path):
    from dclpp_dist.checkpoint import list_checkpoints

    node, bus = _node_with_data(tmp_path)
    try:
        while node.learner.updates < 5:
            node.poll()
        good = node.checkpoint()
        _poison(node.learner)
        for _ in range(2 * LOG_EVERY_UPDATES):
            node.poll()
            if node.finished:
                break
        assert node.finished and node.failed is not None
        assert "non-finite critic optimiser state exp_avg_sq" in node.failed
        assert str(good) in node.failed
        assert node.learner.updates <= 5 + LOG_EVERY_UPDATES  # caught at the next logged window
    finally:
        assert node.close(final_checkpoint=True) is None  # no checkpoint of the broken state
        bus.close()
    assert list_checkpoints(tmp_path) == [good]
    assert (tmp_path / "checkpoints" / "step_000000000.health.json").is_file()


def test_stop_on_nonfinite_false_lets_the_run_go_on(tmp_path):
    node, bus = _node_with_data(tmp_path, ["run.stop_on_nonfinite=false"])
    try:
        node.poll()
        _poison(node.learner)
        for _ in range(LOG_EVERY_UPDATES + 10):
            node.poll()
        assert not node.finished and node.failed is None
        assert node.learner.updates > LOG_EVERY_UPDATES
        assert node.nonfinite_seen is not None
    finally:
        node.close(final_checkpoint=False)
        bus.close()
