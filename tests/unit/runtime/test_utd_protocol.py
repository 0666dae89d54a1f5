"""The learner node keeps the serial protocol: |updates - ratio x env_steps| <= buffer at every
checkpoint, whether the actors outrun the learner or not, after a resume without replay, and
when actors leave or join."""

from __future__ import annotations

import numpy as np
import pytest

from dclpp_dist.config import load_config
from dclpp_dist.learning.checkpoint import list_checkpoints, load_checkpoint
from dclpp_dist.runtime import wiring
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import (
    TransitionChunk,
    decode_control,
    encode_transitions,
    new_incarnation,
)
from tests.runtime_helpers import make_learner_node

BUFFER = 20
CHUNK = 10
TINY = [
    "model.encoder_channels=[8]",
    "model.hidden_width=16",
    "model.n_hidden_layers=1",
    "sac.batch_size=16",
    "replay.capacity=5000",
    "run.checkpoint_every_env_steps=200",
    "run.env_steps=1000",
    "run.warmup_episodes=0",
    f"replay.utd_error_buffer_updates={BUFFER}",
    f"transport.chunk_transitions={CHUNK}",
    "run.run_id=utd",
]


def config(*more: str):
    return load_config([], [*TINY, *more]).checked()


class FakeActors:
    """Actors that send random chunks as fast as asked, obeying the learner's pause."""

    def __init__(self, bus: LocalBus, ids: list[int]):
        self.bus = bus
        self.keys = Keys("utd")
        self.control = bus.subscribe(self.keys.control(), capacity=4, newest_only=True)
        self.paused = False
        self.streams = {i: [new_incarnation(), 0, 0] for i in ids}
        self.tokens = {i: bus.declare_alive(self.keys.alive("actor", i)) for i in ids}
        self.rng = np.random.default_rng(0)
        self.paused_seen = 0

    def leave(self, actor_id: int) -> None:
        self.tokens.pop(actor_id).close()
        self.streams.pop(actor_id)

    def join(self, actor_id: int) -> None:
        self.streams[actor_id] = [new_incarnation(), 0, 0]
        self.tokens[actor_id] = self.bus.declare_alive(self.keys.alive("actor", actor_id))

    def send(self, chunks: int) -> None:
        while (item := self.control.try_recv()) is not None:
            self.paused = decode_control(item[1]).pause
        if self.paused:
            self.paused_seen += 1
            return
        for _ in range(chunks):
            for actor_id, stream in self.streams.items():
                self.bus.put(self.keys.transitions(actor_id), self._frame(actor_id, stream))

    def _frame(self, actor_id: int, stream: list[int]) -> bytes:
        incarnation, seq, first = stream
        t, r = CHUNK, self.rng
        arrays = dict(
            policy_version=np.full(t, -1),
            points=r.random((t, 90, 3)),
            state=r.random((t, 8)),
            action=r.uniform(-1, 1, (t, 2)),
            next_points=r.random((t, 90, 3)),
            next_state=r.random((t, 8)),
            reward=r.random(t),
            terminated=np.zeros(t, bool),
            truncated=np.zeros(t, bool),
        )
        stream[1], stream[2] = seq + 1, first + t
        return encode_transitions(
            TransitionChunk.from_arrays(actor_id, incarnation, seq, first, arrays)
        )

    def close(self) -> None:
        for t in self.tokens.values():
            t.close()
        self.control.close()


def run_until(
    node,
    actors,
    *,
    chunks_per_round: int,
    rounds_per_send: int,
    max_rounds: int,
    check=lambda node: None,
):
    for i in range(max_rounds):
        if node.finished:
            return i
        if i % rounds_per_send == 0:
            actors.send(chunks_per_round)
        node.poll()
        check(node)
    raise AssertionError(
        f"not finished after {max_rounds} rounds: env_steps {node.env_steps}, "
        f"updates {node.learner.updates}, paused {node.paused}"
    )


def checkpoint_gaps(run_dir, ratio: float = 1.0) -> list[float]:
    gaps = []
    for path in list_checkpoints(run_dir):
        data = load_checkpoint(path)
        gaps.append(data["learner"]["updates"] - ratio * data["counters"]["env_steps"])
    return gaps


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.mark.parametrize(
    "chunks_per_round, rounds_per_send", [(3, 1), (1, 25)], ids=["actors_faster", "learner_faster"]
)
def test_every_checkpoint_is_within_the_buffer(tmp_path, chunks_per_round, rounds_per_send):
    cfg = config()
    bus = LocalBus(block_timeout_s=10)
    node = make_learner_node(cfg, bus, tmp_path)
    actors = FakeActors(bus, [0, 1])
    worst = []

    def check(node):
        if node.env_steps >= cfg.sac.batch_size:
            # Never ahead by more than the buffer; never behind by more than buffer + a chunk.
            lag = cfg.sac.utd_ratio * node.env_steps - node.learner.updates
            worst.append(lag)
            assert -BUFFER <= lag <= BUFFER + 2 * CHUNK

    try:
        run_until(
            node,
            actors,
            chunks_per_round=chunks_per_round,
            rounds_per_send=rounds_per_send,
            max_rounds=200_000,
            check=check,
        )
        node.close()
    finally:
        actors.close()
        bus.close()
    gaps = checkpoint_gaps(tmp_path)
    assert len(gaps) >= 5  # 200, 400, 600, 800 and the final one
    assert all(abs(g) <= BUFFER for g in gaps), gaps
    if chunks_per_round > 1:
        assert actors.paused_seen > 0, "the actors were never paused"
        assert max(worst) > BUFFER / 2
    else:
        assert min(worst) < -BUFFER / 2  # the learner waited at the top of the band


def test_resume_without_replay_snapshot_does_not_deadlock(tmp_path):
    """A resumed learner with counters but an empty replay must let actors fill it."""
    cfg = config("run.env_steps=600")
    bus = LocalBus(block_timeout_s=10)
    learner = wiring.make_learner(cfg)
    learner.updates = 390  # as restored from a checkpoint at 400 env steps
    node = make_learner_node(
        cfg, bus, tmp_path, counters={"env_steps": 400, "warm_start_done": True}, learner=learner
    )
    actors = FakeActors(bus, [0, 1])
    try:
        run_until(node, actors, chunks_per_round=3, rounds_per_send=1, max_rounds=100_000)
        node.close()
    finally:
        actors.close()
        bus.close()
    assert node.env_steps >= 600
    assert abs(node.learner.updates - node.env_steps) <= BUFFER


def test_actors_leaving_and_joining_mid_run(tmp_path):
    cfg = config("run.env_steps=800")
    bus = LocalBus(block_timeout_s=10)
    node = make_learner_node(cfg, bus, tmp_path)
    actors = FakeActors(bus, [0, 1])
    try:
        for _ in range(300):
            actors.send(3)
            node.poll()
        for actor_id in (0, 1):
            actors.leave(actor_id)
        # With every actor gone the learner settles inside the buffer and then waits.
        for _ in range(3000):
            node.poll()
        assert node.update_membership() == set()
        lag = node.env_steps - node.learner.updates
        assert -BUFFER <= lag <= BUFFER and not node.paused
        assert not node.limiter.learner_may_update(node.learner.updates, node.env_steps) or (
            node.replay.__len__() < cfg.sac.batch_size
        )
        actors.join(0)
        actors.join(7)
        run_until(node, actors, chunks_per_round=3, rounds_per_send=1, max_rounds=100_000)
        assert node.update_membership() == {0, 7}
        node.close()
    finally:
        actors.close()
        bus.close()
    assert all(abs(g) <= BUFFER for g in checkpoint_gaps(tmp_path))
