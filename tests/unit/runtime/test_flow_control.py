"""Overload slows actors down, it never loses data: an ActorNode and a LearnerNode over one
LocalBus, the learner not decoding for a while, then decoding again."""

from __future__ import annotations

import time

from dclpp_dist.config import load_config
from dclpp_dist.runtime.actor import Actor
from dclpp_dist.runtime.actor_node import WAITING_CREDIT, ActorNode
from dclpp_dist.runtime.learner_node import TRANSITIONS_CAPACITY
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import TransitionSpec, decode_control
from tests.runtime_helpers import make_learner_node
from tests.unit.runtime.test_actor import FakeEnv, FakeExpert
from tests.unit.runtime.test_actor_node import ShapedPolicy
from tests.unit.runtime.test_learner_node import TINY

WINDOW = 3


def make(tmp_path):
    overrides = [*TINY, "run.run_id=node", f"transport.credit_chunks={WINDOW}"]
    cfg = load_config([], [*overrides, "transport.chunk_transitions=5"]).checked()
    bus = LocalBus(block_timeout_s=10)
    node = make_learner_node(cfg, bus, tmp_path, collect_only=True)
    node.spec = TransitionSpec(n_bins=3, channels=2, state_dim=8, max_transitions=20)  # FakeEnv
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    actor_node = ActorNode("node", bus.connect(), actor, credit_chunks=WINDOW)
    return node, actor_node, bus


def queued(node) -> int:
    return len(node._chunks._queue)


def test_an_actor_without_credit_waits_and_resumes_with_nothing_lost(tmp_path):
    node, actor, bus = make(tmp_path)
    try:
        # The learner is up and sends control (credits), but decodes nothing: overloaded.
        for i in range(300):
            actor.poll()
            if i % 10 == 0:
                node.publish_control()
            assert queued(node) <= WINDOW
        assert queued(node) == WINDOW and actor.seq == WINDOW
        assert actor.waiting_credit and actor.status_fields()["mode"] == WAITING_CREDIT
        steps = actor.actor.env_steps
        assert not actor.poll() and actor.actor.env_steps == steps  # no env step meanwhile
        # It decodes again: credits are renewed every 0.5 s, and early once half of them was
        # decoded (else a window per 0.5 s would cap the actor: 6 chunks/s here).
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            actor.poll()
            node.poll()
            assert queued(node) <= WINDOW
        assert actor.seq > 2 * (WINDOW + 3.0 * WINDOW / 0.5), actor.seq
        actor.close()
        node.drain()
        node.read_ledger()
        assert node.env_steps == actor.transitions_sent == actor.actor.env_steps
        assert node.transitions_lost == 0 and node.messages_rejected == 0
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_the_learner_grants_each_members_newest_stream_within_its_receive_queue(tmp_path):
    node, actor, bus = make(tmp_path)
    control = bus.subscribe(node.keys.control(), capacity=10)
    try:
        node.publish_control()
        assert decode_control(control.try_recv()[1]).credits == ()  # nothing received yet
        while actor.seq < 2:
            actor.poll()
        node.drain()
        node.publish_control()
        while (item := control.try_recv()) is not None:
            credits = decode_control(item[1]).credits
        assert credits == ((4, actor.incarnation, actor.seq + WINDOW),)
        assert node.credit_window(1) == WINDOW
        assert node.credit_window(TRANSITIONS_CAPACITY) == 1  # all windows fit the queue
        assert node.credit_window(10 * TRANSITIONS_CAPACITY) == 1
    finally:
        actor.close()
        node.close(final_checkpoint=False)
        bus.close()
