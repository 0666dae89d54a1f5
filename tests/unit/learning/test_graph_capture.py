"""Graph path of the learner on a CPU, with a fake capture: ordering, static inputs, metrics.

`FakeCapture` behaves like a CUDA graph where it matters here: `capture(fn)` records without
running, `replay()` runs `fn()` again reading the same static inputs and rewrites the same output
tensors in place. It checks at capture time that no replay sample is in flight.
"""

import dataclasses
import functools
import math
import threading
import time

import pytest
import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import ModelConfig, ReplayConfig, SACConfig, load_config
from dclpp_dist.learning.graph_capture import GRAPH_WARMUP_CALLS, GraphedUpdate
from dclpp_dist.learning.learner import Learner
from dclpp_dist.learning.replay import drain_prefetch, make_replay
from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.learner_node import LearnerNode
from dclpp_dist.transport.local_bus import LocalBus

MODEL = ModelConfig(
    encoder_channels=(8,), hidden_width=16, n_hidden_layers=1, motion_warmup_updates=4
)
SAC = SACConfig(batch_size=16)
SAMPLE_DELAY_S = 0.2

pytestmark = pytest.mark.usefixtures("one_torch_thread")


class _FakeGraph:
    def __init__(self, fn):
        self.fn, self.outputs = fn, None

    def replay(self):
        new = self.fn()
        if self.outputs is None:
            self.outputs = new.clone()
        else:
            self.outputs.update_(new)  # a graph writes its static outputs in place


class FakeCapture:
    """A `GraphCapture` for CPUs; `in_flight()` says how many replay samples are being gathered."""

    def __init__(self, in_flight=lambda: 0):
        self.in_flight = in_flight
        self.events: list[str] = []
        self.in_flight_at_capture: int | None = None

    def warm_up(self, fn):
        self.events.append("warm_up")
        return fn()

    def capture(self, fn):
        self.events.append("capture")
        self.in_flight_at_capture = self.in_flight()
        graph = _FakeGraph(fn)
        original = graph.replay

        def replay():
            self.events.append("replay")
            original()

        graph.replay = replay
        return graph


class SlowSampling:
    """Wraps a replay's sampler: each sample takes SAMPLE_DELAY_S and counts as in flight."""

    def __init__(self, rb):
        self.active = 0
        self._lock = threading.Lock()
        inner = rb._sampler.sample

        @functools.wraps(inner)
        def sample(*args, **kwargs):
            with self._lock:
                self.active += 1
            try:
                time.sleep(SAMPLE_DELAY_S)
                return inner(*args, **kwargs)
            finally:
                with self._lock:
                    self.active -= 1

        rb._sampler.sample = sample
        self.rb = rb

    def in_flight(self) -> int:
        """Samples being gathered or queued and not yet finished."""
        return max(self.active, sum(not f.done() for f in self.rb._prefetch_queue))


def _replay(tmp_path, prefetch):
    rb = make_replay(
        ReplayConfig(capacity=500, prefetch_batches=prefetch),
        tmp_path / "replay",
        SAC.batch_size,
        "cpu",
    )
    rb.extend(synthetic_transitions(500, "b0", seed=0))
    return rb


def test_the_capture_waits_for_the_prefetch_threads(tmp_path):
    rb = _replay(tmp_path, prefetch=2)
    slow = SlowSampling(rb)
    capture = FakeCapture(slow.in_flight)
    learner = Learner(MODEL, SAC, "b0", capture=capture)
    learner.before_capture = lambda: drain_prefetch(rb)
    for _ in range(GRAPH_WARMUP_CALLS + 3):
        learner.update(rb.sample())
    assert capture.events == ["warm_up"] * GRAPH_WARMUP_CALLS + ["capture"] + ["replay"] * 3
    assert capture.in_flight_at_capture == 0


def test_without_the_drain_the_fake_capture_sees_samples_in_flight(tmp_path):
    # The check above can fail: with no drain, the prefetch threads are still gathering.
    rb = _replay(tmp_path, prefetch=2)
    slow = SlowSampling(rb)
    capture = FakeCapture(slow.in_flight)
    learner = Learner(MODEL, SAC, "b0", capture=capture)
    for _ in range(GRAPH_WARMUP_CALLS + 1):
        learner.update(rb.sample())
    assert capture.in_flight_at_capture > 0
    drain_prefetch(rb)


def test_the_learner_node_drains_the_replay_before_the_capture(tmp_path):
    cfg = load_config(
        [],
        [
            "model.encoder_channels=[8]",
            "model.hidden_width=16",
            "model.n_hidden_layers=1",
            "sac.batch_size=16",
            "replay.capacity=500",
            "replay.prefetch_batches=2",
            "run.checkpoint_every_env_steps=1000000",
            "run.env_steps=1000000",
        ],
    ).checked()
    replay = wiring.make_replay(cfg, tmp_path)
    slow = SlowSampling(replay)
    capture = FakeCapture(slow.in_flight)
    learner = Learner(cfg.model, cfg.sac, cfg.observation.variant, capture=capture)
    bus = LocalBus()
    node = LearnerNode(cfg, bus, learner, replay, wiring.make_limiter(cfg), tmp_path)
    try:
        node.replay.extend(synthetic_transitions(400, cfg.observation.variant))
        node.env_steps = 400
        while learner.updates < GRAPH_WARMUP_CALLS + 2:
            node.poll()
        assert learner.captured and capture.in_flight_at_capture == 0
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def _params(learner):
    return {
        **{f"a.{k}": v.detach().clone() for k, v in learner.actor.named_parameters()},
        **{f"c.{k}": v.detach().clone() for k, v in learner.critic.named_parameters()},
        **{f"t.{k}": v.detach().clone() for k, v in learner.loss.target_critic.named_parameters()},
    }


@pytest.mark.parametrize("variant", ["b0", "g2"])
def test_graph_replays_read_each_new_batch_like_eager_updates(variant):
    # A graph that kept reading a stale batch would drift from the eager learner at once.
    batches = [synthetic_transitions(SAC.batch_size, variant, seed=s) for s in range(12)]
    learners = {}
    for name, capture in (("eager", None), ("graph", FakeCapture())):
        torch.manual_seed(0)
        learner = Learner(MODEL, SAC, variant, capture=capture)
        metrics = []
        for batch in batches:
            learner.update(batch)
            metrics.append(learner.last_metrics())
        learners[name] = (learner, metrics)
    graph, eager = learners["graph"][0], learners["eager"][0]
    assert graph.captured and not eager.captured
    for step, (m_graph, m_eager) in enumerate(zip(learners["graph"][1], learners["eager"][1])):
        assert m_graph == m_eager, step
    p_graph, p_eager = _params(graph), _params(eager)
    for key in p_eager:
        torch.testing.assert_close(p_graph[key], p_eager[key], rtol=0, atol=0, msg=key)


def test_metrics_keys_flow_through_the_graph_path_whatever_update_returns():
    class MoreMetrics(Learner):
        def _update(self, batch):
            metrics = super()._update(batch)
            metrics["points_max"] = batch.get("points").amax()
            return metrics

    learner = MoreMetrics(MODEL, SAC, "b0", capture=FakeCapture())
    batch = None
    for s in range(GRAPH_WARMUP_CALLS + 3):
        batch = synthetic_transitions(SAC.batch_size, "b0", seed=s)
        learner.update(batch)
    metrics = learner.last_metrics()
    assert metrics["points_max"] == pytest.approx(batch.get("points").amax().item())
    assert math.isfinite(metrics["loss_qvalue"]) and metrics["updates"] == GRAPH_WARMUP_CALLS + 3


def test_loading_a_state_into_a_captured_learner_is_refused():
    learner = Learner(MODEL, SAC, "b0", capture=FakeCapture())
    state = Learner(MODEL, SAC, "b0").state_dict()
    for s in range(GRAPH_WARMUP_CALLS + 1):
        learner.update(synthetic_transitions(SAC.batch_size, "b0", seed=s))
    with pytest.raises(RuntimeError, match="before the first update"):
        learner.load_state_dict(state)


def test_graphed_update_copies_into_the_same_static_inputs_every_call():
    seen = []

    def fn(batch):
        seen.append((batch.get("points").data_ptr(), batch.get("points").sum().item()))
        return batch.select("state").clone()

    graphed = GraphedUpdate(fn, FakeCapture(), warmup_calls=2, device="cpu")
    batches = [synthetic_transitions(8, "f1", seed=s) for s in range(5)]
    for batch in batches:
        graphed(batch)
    assert len({ptr for ptr, _ in seen}) == 1
    assert [total for _, total in seen] == pytest.approx(
        [b.get("points").sum().item() for b in batches]
    )
    with pytest.raises(ValueError):
        GraphedUpdate(fn, FakeCapture(), warmup_calls=0, device="cpu")


def test_graph_mode_needs_no_config_switch_on_the_cpu():
    # sac.cudagraphs only takes effect on CUDA; on the CPU the learner stays eager.
    learner = Learner(MODEL, dataclasses.replace(SAC, cudagraphs=True), "b0")
    for s in range(GRAPH_WARMUP_CALLS + 2):
        learner.update(synthetic_transitions(SAC.batch_size, "b0", seed=s))
    assert not learner.captured and learner.warmup_updates == 0


def test_warmup_updates_end_exactly_with_the_capture():
    learner = Learner(MODEL, SAC, "b0", capture=FakeCapture())
    for s in range(learner.warmup_updates):
        assert not learner.captured
        learner.update(synthetic_transitions(SAC.batch_size, "b0", seed=s))
    assert learner.captured and learner.warmup_updates == GRAPH_WARMUP_CALLS + 1
    compiled = Learner(MODEL, dataclasses.replace(SAC, compile=True), "b0")
    assert compiled.warmup_updates >= 2  # compile and a possible recompile stay out of timings


SYNCING_METHODS = ("item", "tolist", "cpu", "numpy", "__bool__", "__int__", "__float__")
"""Tensor methods that wait for the device on CUDA: an update must call none of them."""


@pytest.mark.parametrize("mode", ["eager", "graph"])
def test_updates_read_nothing_back_to_the_host(monkeypatch, mode):
    # A CPU proxy of "no host sync per update" (the CUDA test uses torch's sync debug mode).
    learner = Learner(MODEL, SAC, "g2", capture=FakeCapture() if mode == "graph" else None)
    batches = [synthetic_transitions(SAC.batch_size, "g2", seed=s) for s in range(12)]
    for batch in batches[: GRAPH_WARMUP_CALLS + 1]:
        learner.update(batch)
    calls = []
    for name in SYNCING_METHODS:
        original = getattr(torch.Tensor, name)

        def spy(self, *args, _name=name, _original=original, **kwargs):
            calls.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, spy)
    for batch in batches[GRAPH_WARMUP_CALLS + 1 :]:
        learner.update(batch)
    assert calls == []
    learner.last_metrics()  # reading the metrics is the one place that syncs
    assert "tolist" in calls
    monkeypatch.undo()
