"""ActorNode over LocalBus with a fake env: waits for a learner, obeys pause, sends chunks in
sequence, adopts a new lineage (sending the cut chunk), notices the end of the run."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from dclpp_dist.runtime import actor_node
from dclpp_dist.runtime.actor import Actor
from dclpp_dist.runtime.actor_node import ActorNode
from dclpp_dist.runtime.status import decode_status
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import (
    Control,
    Credit,
    TransitionSpec,
    Weights,
    decode_transitions,
    encode_control,
    encode_weights,
)
from tests.unit.runtime.test_actor import FakeEnv, FakeExpert, FakePolicy

KEYS = Keys("node")
SPEC = TransitionSpec(n_bins=3, channels=2, state_dim=8)


class ShapedPolicy(FakePolicy):
    def weight_shapes(self):
        return {"w": (2,)}


def weights(version, epoch):
    return encode_weights(Weights(version, 0.0, True, {"w": np.zeros(2, np.float32)}, epoch=epoch))


def make(**node_kw):
    bus = LocalBus()
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    node = ActorNode("node", bus, actor, **node_kw)
    chunks = bus.subscribe(KEYS.transitions_all(), capacity=100)
    return bus, node, chunks


def received(chunks):
    out = []
    while (item := chunks.try_recv()) is not None:
        out.append(decode_transitions(item[1], SPEC, key_actor_id=4))
    return out


def test_waits_for_a_learner_then_steps_and_sends_in_sequence():
    bus, node, chunks = make()
    try:
        assert not any(node.poll() for _ in range(10)) and node.actor.env_steps == 0
        token = bus.declare_alive(KEYS.alive("learner", 0))
        for _ in range(12):
            node.poll()
        got = received(chunks)
        # One chunk before the learner grants any (credit.FIRST_WINDOW_CHUNKS), then it waits.
        assert [(c.seq, c.first_transition_index) for c in got] == [(0, 0)]
        assert node.status_fields()["mode"] == "waiting_credit"
        grant = (Credit(4, node.incarnation, 2),)
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0, credits=grant)))
        for _ in range(12):
            node.poll()
        got += received(chunks)
        assert [(c.seq, c.first_transition_index) for c in got] == [(0, 0), (1, 5)]
        assert len({c.incarnation for c in got}) == 1
        bus.put_latest(KEYS.control(), encode_control(Control(True, 0, 0)))
        steps = node.actor.env_steps
        assert not any(node.poll() for _ in range(5)) and node.paused
        assert node.actor.env_steps == steps
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0)))
        assert node.poll() and not node.paused
        assert not node.run_finished
        bus.put_latest(KEYS.control(), encode_control(Control(True, 0, 0, run_finished=True)))
        node.poll()
        assert node.run_finished
        token.close()
    finally:
        node.close()
        bus.close()


def test_a_new_lineage_is_adopted_at_once_and_the_cut_chunk_is_sent():
    bus, node, chunks = make(credit_chunks=None)  # no credits: lineage alone decides
    try:
        bus.declare_alive(KEYS.alive("learner", 0))
        bus.put_latest(KEYS.weights(), weights(900, epoch=1))
        for _ in range(8):
            node.poll()
        received(chunks)
        bus.put_latest(KEYS.weights(), weights(3, epoch=2))  # a resumed learner
        node.poll()
        assert node.actor.policy_version == 3 and node.actor.policy_epoch == 2
        got = received(chunks)
        assert got and got[0].policy_epoch == 1  # the old lineage's partial chunk
        status = node.status_fields()
        assert status["policy_version"] == 3 and status["policy_epoch"] == 2
    finally:
        node.close()
        bus.close()


@pytest.mark.parametrize("uptime_s", [10.0, None], ids=["fresh-boot", "this-machine"])
def test_every_pause_and_resume_is_published_at_once_not_at_the_next_status_period(
    monkeypatch, uptime_s
):
    if uptime_s is not None:
        # A machine booted 10 s ago: monotonic time is below the status period (was a bug).
        monkeypatch.setattr(actor_node, "time", SimpleNamespace(monotonic=lambda: uptime_s))
    bus, node, _ = make()
    node.status_every_s = 3600.0
    statuses = bus.subscribe(KEYS.status("actor", 4), capacity=100)
    try:
        token = bus.declare_alive(KEYS.alive("learner", 0))
        node.poll()
        while statuses.try_recv() is not None:
            pass
        seen = []
        for pause in (True, False, True):
            bus.put_latest(KEYS.control(), encode_control(Control(pause, 0, 0)))
            node.poll()
            node.poll()  # no further status while the state holds
            while (item := statuses.try_recv()) is not None:
                seen.append(decode_status(item[1])["paused"])
        assert seen == [True, False, True]
        token.close()
    finally:
        node.close()
        bus.close()


class Clock:
    """A monotonic clock the test moves by hand."""

    def __init__(self, now_s: float = 1000.0):
        self.now_s = now_s

    def monotonic(self) -> float:
        return self.now_s


def test_collection_waits_while_the_learner_is_silent_and_goes_on_when_heard(monkeypatch):
    # A learner that stops sending control (a checkpoint, a partition) must stop the actor
    # before a reliable put fills the link: Zenoh cannot close a link a put waits on.
    clock = Clock()
    monkeypatch.setattr(actor_node, "time", clock)
    bus, node, chunks = make()
    node.learner_silent_s = 2.0
    statuses = bus.subscribe(KEYS.status("actor", 4), capacity=100)
    try:
        token = bus.declare_alive(KEYS.alive("learner", 0))
        assert node.poll()  # no control heard yet: nothing is known, so no wait
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0)))
        assert node.poll()  # heard now
        clock.now_s += 1.9
        assert node.poll() and not node.learner_silent
        clock.now_s += 0.2  # 2.1 s after the last control
        steps = node.actor.env_steps
        assert not any(node.poll() for _ in range(5))
        assert node.learner_silent and not node.paused and node.actor.env_steps == steps
        clock.now_s += 1.0  # a status period: observers see why the actor stands still
        node.poll()
        last = None
        while (item := statuses.try_recv()) is not None:
            last = decode_status(item[1])
        assert last["learner_silent"] is True and last["env_steps"] == steps
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0)))
        assert node.poll() and not node.learner_silent
        assert node.actor.env_steps == steps + 1
        # The learner goes (a lease ran out) and comes back: its new link is judged afresh.
        clock.now_s += 5.0
        token.close()
        assert not node.poll() and not node.learner_alive and not node.learner_silent
        token = bus.declare_alive(KEYS.alive("learner", 0))
        assert node.poll() and node.learner_alive and not node.learner_silent
        token.close()
    finally:
        node.close()
        bus.close()


def test_a_silent_learner_never_stops_a_node_built_without_the_rule(monkeypatch):
    # Serial mode: learner and actor share one loop, so a long learner poll is not silence.
    clock = Clock()
    monkeypatch.setattr(actor_node, "time", clock)
    bus, node, _ = make()
    node.learner_silent_s = None
    try:
        token = bus.declare_alive(KEYS.alive("learner", 0))
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0)))
        assert node.poll()
        clock.now_s += 3600.0
        assert all(node.poll() for _ in range(3)) and not node.learner_silent
        token.close()
    finally:
        node.close()
        bus.close()


def test_the_serial_loop_builds_its_actor_without_the_silence_rule_nor_credits(
    monkeypatch, tmp_path
):
    from dclpp_dist.config import load_config
    from dclpp_dist.runtime import serial

    built = []

    class Spy(ActorNode):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            built.append((self.learner_silent_s, self.credit))

    monkeypatch.setattr(serial, "ActorNode", Spy)
    cfg = load_config(
        overrides=["scenario.n_obstacles=2", "replay.capacity=1000", "sac.batch_size=8"]
    )
    serial.run_serial(
        cfg, tmp_path / "run", out=open(tmp_path / "log", "w"), should_stop=lambda: True
    )
    assert built == [(None, None)]  # one loop drains every round: nothing queues


def test_an_actor_without_a_learner_says_so_at_once_and_every_30_s_with_its_endpoint(caplog):
    import logging

    now = [1000.0]
    bus = LocalBus()
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    node = ActorNode("node", bus, actor, endpoint="tcp/10.0.0.5:7447", clock=lambda: now[0])
    token = None
    try:
        with caplog.at_level(logging.INFO, logger="dclpp"):
            for dt in (0.0, 1.0, 28.0, 1.5, 10.0, 20.0):  # t = 0, 1, 29, 30.5, 40.5, 60.5 s
                now[0] += dt
                node.poll()
            token = bus.declare_alive(KEYS.alive("learner", 0))
            now[0] += 60.0
            node.poll()  # the learner is up: no more notices
        waiting = [r.getMessage() for r in caplog.records if "waiting for a learner" in r.msg]
        assert waiting == [
            "actor 4: waiting for a learner of run 'node' on tcp/10.0.0.5:7447 (0 s so far)",
            "actor 4: waiting for a learner of run 'node' on tcp/10.0.0.5:7447 (30 s so far)",
            "actor 4: waiting for a learner of run 'node' on tcp/10.0.0.5:7447 (60 s so far)",
        ]
    finally:
        if token is not None:
            token.close()
        bus.close()


def test_an_actor_back_at_a_lingering_finished_learner_hears_it_by_query():
    """An actor cut off when the run ended (the final control went while it was away) asks
    `run/finished` as soon as it sees the learner again, and stops; while the learner trains,
    the query has no answer and the actor goes on."""
    bus, node, _chunks = make()
    finished = [False]

    def answer():
        if not finished[0]:
            return None
        return encode_control(Control(True, 9, 9, run_finished=True))

    serving = bus.serve(KEYS.run_finished(), answer)
    token = bus.declare_alive(KEYS.alive("learner", 0))
    try:
        for _ in range(5):
            node.poll()
        assert not node.run_finished and node.status_fields()["run_finished"] is False
        token.close()
        node.poll()  # the learner is gone (the actor's side of a partition)
        assert not node.learner_alive
        finished[0] = True
        token = bus.declare_alive(KEYS.alive("learner", 0))
        node.poll()
        assert node.run_finished
        assert node.status_fields()["run_finished"] is True
    finally:
        token.close()
        serving.close()
        bus.close()


def test_the_status_says_how_long_the_actor_has_not_seen_a_learner():
    now = [500.0]
    bus = LocalBus()
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    node = ActorNode("node", bus, actor, clock=lambda: now[0])
    try:
        node.poll()
        now[0] += 42.0
        node.poll()
        assert node.status_fields()["learner_unheard_s"] == 42.0
        token = bus.declare_alive(KEYS.alive("learner", 0))
        node.poll()
        assert node.status_fields()["learner_unheard_s"] == 0.0
        token.close()
    finally:
        bus.close()


def test_a_held_chunk_goes_out_when_a_new_learner_epoch_grants_a_fresh_window():
    bus = LocalBus()
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    node = ActorNode("node", bus, actor, credit_chunks=2)
    chunks = bus.subscribe(KEYS.transitions_all(), capacity=100)
    try:
        bus.declare_alive(KEYS.alive("learner", 0))
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0, epoch=7, credits=())))
        for _ in range(40):
            node.poll()
        assert [c.seq for c in received(chunks)] == [0, 1] and node.waiting_credit
        assert node.status_fields()["mode"] == actor_node.WAITING_CREDIT
        # A restarted learner knows nothing of the stream: without a fresh window, a deadlock.
        bus.put_latest(KEYS.control(), encode_control(Control(False, 0, 0, epoch=8, credits=())))
        for _ in range(40):
            node.poll()
        got = received(chunks)
        assert [c.seq for c in got] == [2, 3] and {c.learner_epoch for c in got} == {8}
        assert node.waiting_credit
    finally:
        node.close()  # the held chunk and the partial one go out: a close never waits
        bus.close()
    assert node.transitions_sent == node.actor.env_steps
