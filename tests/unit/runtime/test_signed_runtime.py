"""Signed runs over LocalBus: only the learner commands the fleet, nothing captured replays.

Each test plays one attack of issue 26 against the real nodes: an actor host with its own keys
forging weights, control or another host's stream; a restarted learner re-offered the chunks it
took before; a captured control message (`run_finished` among them) sent again; a frame of
another run that shares the secret; statuses without the run's seal.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from dclpp_dist.config import load_config
from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.actor import Actor
from dclpp_dist.runtime.actor_node import ActorNode
from dclpp_dist.runtime.status import StatusPublisherState, encode_status
from dclpp_dist.transport.auth import Credentials
from dclpp_dist.transport.key_files import init_key_dir, load_credentials
from dclpp_dist.transport.keys import Keys
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import (
    Control,
    Weights,
    decode_control,
    decode_weights,
    encode_control,
    encode_transitions,
    encode_weights,
)
from tests.runtime_helpers import make_learner_node
from tests.unit.runtime.test_actor import FakeEnv, FakeExpert
from tests.unit.runtime.test_actor_node import ShapedPolicy
from tests.unit.runtime.test_learner_node import TINY
from tests.unit.transport.test_messages import make_chunk

pytestmark = pytest.mark.usefixtures("one_torch_thread")

RUN = "utd"
KEYS = Keys(RUN)
SECRET = Credentials(secret=b"0123456789abcdef0123456789abcdef")
EPOCH = 1_765_000_000_000
"""A learner epoch (milliseconds of wall-clock time, as `next_epoch` makes them)."""


@pytest.fixture(scope="module")
def key_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("keys") / "run"
    init_key_dir(d, ["a", "b"])
    return d


def learner_node(run_dir, credentials, counters=None, bus=None):
    cfg = load_config([], [*TINY, f"run.run_id={RUN}", "transport.chunk_transitions=10"])
    cfg = cfg.checked()
    torch.manual_seed(0)
    bus = bus or LocalBus(block_timeout_s=10)
    node = make_learner_node(cfg, bus, run_dir, credentials=credentials, counters=counters)
    return node, bus


def chunk_frame(creds, seq, epoch, actor_id=0, incarnation=11, run=RUN, t=5):
    """A chunk of `t` transitions sealed by `creds` for `epoch` on actor_id's key of `run`."""
    chunk = replace(
        make_chunk(t=t, actor_id=actor_id, seq=seq, first=seq * t, incarnation=incarnation),
        learner_epoch=epoch,
    )
    key = Keys(run).transitions(actor_id)
    return encode_transitions(chunk, seal=None if creds is None else creds.seal(run, key))


def offer(node, bus, frames, actor_id=0) -> dict:
    """Put `frames` on actor_id's transitions key; the learner's rejections by reason after."""
    for frame in frames:
        bus.put(KEYS.transitions(actor_id), frame)
    node.drain()
    return dict(node.rejected_by_reason)


def actor_node(credentials, bus=None):
    bus = bus or LocalBus()
    actor = Actor(FakeEnv(), ShapedPolicy(), FakeExpert(), actor_id=4, chunk_transitions=5, seed=0)
    return ActorNode(RUN, bus, actor, credentials=credentials, learner_silent_s=None), bus


def learner_weights(creds, version, epoch, counter=0) -> bytes:
    w = Weights(version, 0.0, True, {"w": np.zeros(2, np.float32)}, epoch=epoch, counter=counter)
    return encode_weights(w, seal=creds.seal(RUN, KEYS.weights()))


def learner_control(creds, epoch, counter, pause=False, run_finished=False) -> bytes:
    c = Control(pause, 0, 0, run_finished=run_finished, epoch=epoch, counter=counter)
    return encode_control(c, seal=creds.seal(RUN, KEYS.control()))


def joined(node, bus, learner_creds, epoch=EPOCH):
    """The actor node meets a learner of `epoch` that serves its weights; returns the token."""
    frame = learner_weights(learner_creds, 0, epoch)
    bus.serve(KEYS.weights_latest(), lambda: frame)
    token = bus.declare_alive(KEYS.alive("learner", 0))
    node.poll()
    assert node.actor.has_weights and node.actor.policy_epoch == epoch
    return token


# ---- item 2: only the learner sends weights and control ---------------------------------------


def test_an_actor_host_with_its_own_keys_cannot_forge_weights_or_control(key_dir):
    learner = load_credentials(key_dir / "learner", "learner")
    host_a = load_credentials(key_dir / "a", "actor")
    host_b = load_credentials(key_dir / "b", "actor")  # a whole actor host's credentials
    node, bus = actor_node(host_a)
    try:
        joined(node, bus, learner)
        # Weights with the largest epoch would outrank every genuine frame for good.
        bus.put_latest(KEYS.weights(), learner_weights(host_b, 10**9, 2**63 - 1))
        bus.put_latest(KEYS.control(), learner_control(host_b, 2**63 - 1, 0, run_finished=True))
        bus.put_latest(KEYS.control(), learner_control(host_b, EPOCH, 99, pause=True))
        node.poll()
        assert (node.weights_rejected, node.control_rejected) == (1, 2)
        assert node.actor.policy_epoch == EPOCH and node.actor.policy_version == 0
        assert not node.run_finished and not node.paused
        # Control of the genuine learner is taken (the rejections were about the signer).
        bus.put_latest(KEYS.control(), learner_control(learner, EPOCH, 1, pause=True))
        node.poll()
        assert node.paused and node.control_rejected == 2
        bus.put_latest(KEYS.control(), learner_control(learner, EPOCH, 2, run_finished=True))
        node.poll()
        assert node.run_finished
    finally:
        node.close()
        bus.close()


def test_the_learners_frames_verify_with_its_public_key_only(key_dir, tmp_path):
    learner = load_credentials(key_dir / "learner", "learner")
    host_a = load_credentials(key_dir / "a", "actor")
    node, bus = learner_node(tmp_path, learner)
    control = bus.subscribe(KEYS.control(), capacity=4)
    try:
        node.publish_control()
        frame = bus.query(KEYS.weights_latest(), 1.0)
        w = decode_weights(frame, check=host_a.learner_check(RUN, KEYS.weights()))
        assert w.epoch == node.epoch
        c = decode_control(control.try_recv()[1], check=host_a.learner_check(RUN, KEYS.control()))
        assert (c.epoch, c.counter) == (node.epoch, 1)  # weights were frame 0
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_one_actor_host_cannot_silence_another_hosts_stream(key_dir, tmp_path):
    learner = load_credentials(key_dir / "learner", "learner")
    host_a = load_credentials(key_dir / "a", "actor")
    host_b = load_credentials(key_dir / "b", "actor")
    node, bus = learner_node(tmp_path, learner)
    try:
        assert offer(node, bus, [chunk_frame(host_a, 0, node.epoch)]) == {}
        # b claims a's actor id and incarnation with a far-ahead sequence number.
        assert offer(node, bus, [chunk_frame(host_b, 10**9, node.epoch)]) == {}
        assert offer(node, bus, [chunk_frame(host_a, 1, node.epoch)]) == {}  # not replayed_seq
        assert node.tracker.expected(0, 11, host_a.sender) == (2, 10)
        assert node.transitions_lost == 0
    finally:
        node.close(final_checkpoint=False)
        bus.close()


# ---- item 3: nothing captured can be replayed -------------------------------------------------


@pytest.mark.parametrize("creds", [SECRET, None], ids=["run-secret", "unauthenticated"])
def test_a_restarted_learner_refuses_the_chunks_it_took_before(tmp_path, creds):
    from dclpp_dist.runtime.resume import restore_learner

    first, bus = learner_node(tmp_path, creds)
    frames = [chunk_frame(creds, seq, first.epoch) for seq in range(3)]
    assert offer(first, bus, frames) == {} and first.env_steps == 15
    first.checkpoint()
    first.close(final_checkpoint=False)
    bus.close()

    cfg = first.cfg
    learner, replay = wiring.make_learner(cfg), wiring.make_replay(cfg, tmp_path)
    counters = restore_learner(tmp_path, cfg, learner, replay)
    resumed, bus = learner_node(tmp_path, creds, counters=counters)
    try:
        assert resumed.epoch > first.epoch and resumed.env_steps == 15
        expected = {"stale_epoch": 3} if creds is not None else {"replayed_seq": 3}
        assert offer(resumed, bus, frames) == expected
        assert resumed.env_steps == 15
        # The actor's stream goes on under the new epoch, its gap not counted as loss.
        assert offer(resumed, bus, [chunk_frame(creds, 5, resumed.epoch)]) == expected
        assert resumed.env_steps == 20 and resumed.transitions_lost == 0
    finally:
        resumed.close(final_checkpoint=False)
        bus.close()


def test_a_captured_control_message_sent_again_does_nothing():
    node, bus = actor_node(SECRET)
    old_finish = learner_control(SECRET, EPOCH - 60_000, 900, run_finished=True)  # a past run
    pause = learner_control(SECRET, EPOCH, 3, pause=True)
    try:
        joined(node, bus, SECRET)
        bus.put_latest(KEYS.control(), pause)
        bus.put_latest(KEYS.control(), learner_control(SECRET, EPOCH, 4, pause=False))
        node.poll()
        assert not node.paused and node.control_rejected == 0
        for frame in (pause, old_finish):
            bus.put_latest(KEYS.control(), frame)
            node.poll()
        assert not node.paused and not node.run_finished and node.control_rejected == 2
    finally:
        node.close()
        bus.close()


def test_a_fresh_actor_never_exits_on_a_past_incarnations_run_finished():
    node, bus = actor_node(SECRET)
    token = bus.declare_alive(KEYS.alive("learner", 0))  # no weights served
    try:
        bus.put_latest(KEYS.control(), learner_control(SECRET, EPOCH, 900, run_finished=True))
        node.poll()
        assert not node.run_finished
        # The same message from the learner whose weights it holds ends the run.
        bus.put_latest(KEYS.weights(), learner_weights(SECRET, 2, EPOCH))
        bus.put_latest(KEYS.control(), learner_control(SECRET, EPOCH, 901, run_finished=True))
        node.poll()
        assert node.run_finished
    finally:
        token.close()
        node.close()
        bus.close()


def test_with_credentials_an_actor_collects_only_once_it_heard_the_learners_epoch():
    node, bus = actor_node(SECRET)
    chunks = bus.subscribe(KEYS.transitions_all(), capacity=100)
    token = bus.declare_alive(KEYS.alive("learner", 0))  # alive, but nothing heard yet
    try:
        assert not any(node.poll() for _ in range(10))
        bus.put_latest(KEYS.control(), learner_control(SECRET, EPOCH, 0))
        for _ in range(12):
            node.poll()
        from dclpp_dist.transport.messages import TransitionSpec, decode_transitions

        spec = TransitionSpec(n_bins=3, channels=2, state_dim=8)
        item = chunks.try_recv()
        got = decode_transitions(item[1], spec, check=SECRET.actor_check(RUN, item[0]))
        assert got.learner_epoch == EPOCH
    finally:
        token.close()
        node.close()
        bus.close()


def test_a_frame_of_another_run_that_shares_the_secret_is_refused(tmp_path):
    node, bus = learner_node(tmp_path, SECRET)
    try:
        other = chunk_frame(SECRET, 0, node.epoch, run="other")  # sealed for dclpp/other/...
        assert offer(node, bus, [other]) == {"bad_tag": 1}
        other_key = chunk_frame(SECRET, 0, node.epoch, actor_id=1)  # sealed for transitions/1
        assert offer(node, bus, [other_key]) == {"bad_tag": 2}
        status = StatusPublisherState("other", "actor", 0).message(**actor_fields())
        sealed = encode_status(status, seal=SECRET.seal("other", "dclpp/other/status/actor/0"))
        bus.put(KEYS.status("actor", 0), sealed)
        node.read_ledger()
        assert dict(node.rejected_by_reason) == {"bad_tag": 2, "key_mismatch": 1}
        status = StatusPublisherState(RUN, "actor", 0).message(**actor_fields())
        sealed = encode_status(status, seal=SECRET.seal("other", "dclpp/other/status/actor/0"))
        bus.put(KEYS.status("actor", 0), sealed)
        node.read_ledger()
        assert dict(node.rejected_by_reason) == {"bad_tag": 3, "key_mismatch": 1}
    finally:
        node.close(final_checkpoint=False)
        bus.close()
    actor, abus = actor_node(SECRET)
    try:
        joined(actor, abus, SECRET)
        finish = Control(True, 0, 0, run_finished=True, epoch=EPOCH, counter=5)
        other_run = encode_control(finish, seal=SECRET.seal("other", "dclpp/other/control"))
        abus.put_latest(KEYS.control(), other_run)
        actor.poll()
        assert actor.control_rejected == 1 and not actor.run_finished
    finally:
        actor.close()
        abus.close()


def actor_fields(**over):
    fields = dict(
        env_steps=10,
        env_steps_per_s=1.0,
        episodes=0,
        policy_version=-1,
        transitions_sent=10,
        mode="pid",
        incarnation=11,
    )
    fields.update(over)
    return fields


def test_with_a_secret_the_ledger_takes_authenticated_statuses_only(tmp_path):
    node, bus = learner_node(tmp_path, SECRET)
    state = StatusPublisherState(RUN, "actor", 0)
    key = KEYS.status("actor", 0)
    tokens = [bus.declare_alive(KEYS.alive("actor", i)) for i in (0, 9)]
    try:
        assert offer(node, bus, [chunk_frame(SECRET, 0, node.epoch)]) == {}
        # Unsealed, it would set the stream's sent count and so its loss to anything.
        bus.put(key, encode_status(state.message(**actor_fields(transitions_sent=10**9))))
        node.read_ledger()
        assert dict(node.rejected_by_reason) == {"missing_tag": 1} and not node.ledger._sent
        assert node.update_membership() == set()  # liveliness alone vouches for nobody
        sealed = encode_status(state.message(**actor_fields()), seal=SECRET.seal(RUN, key))
        bus.put(key, sealed)
        node.read_ledger()
        assert dict(node.ledger._sent) == {(0, 11, "run"): 10}
        assert node.update_membership() == {0}  # 9 has a token, but no authenticated status
        bus.put(key, sealed)  # captured and sent again
        node.read_ledger()
        assert dict(node.rejected_by_reason) == {"missing_tag": 1, "replayed": 1}
    finally:
        for token in tokens:
            token.close()
        node.close(final_checkpoint=False)
        bus.close()


# ---- issue 27 item 1: actors follow the live learner's lineage, whatever its number ------------


def test_actors_follow_a_resumed_learner_whose_epoch_is_lower(key_dir):
    """The learner resumed on a host whose epoch came out lower (before the epoch file: its
    predecessor died before a checkpoint, and this host's clock is behind). Its token carries
    its epoch, so the actors take its weights and control at once; the gone lineage's frames
    are refused from then on, and chunks name the live epoch."""
    learner = load_credentials(key_dir / "learner", "learner")
    host_a = load_credentials(key_dir / "a", "actor")
    node, bus = actor_node(host_a)
    high, low = EPOCH + 1000, EPOCH
    chunks = bus.subscribe(KEYS.transitions_all(), capacity=100)
    try:
        old = learner_weights(learner, 7, high)
        serving = bus.serve(KEYS.weights_latest(), lambda: old)
        token = bus.declare_alive(KEYS.learner_alive(high))
        node.poll()
        assert node.actor.policy_epoch == high
        bus.put_latest(KEYS.control(), learner_control(learner, high, 50))
        node.poll()
        token.close()
        serving.close()
        node.poll()  # the old learner is gone
        new = learner_weights(learner, 0, low)
        bus.serve(KEYS.weights_latest(), lambda: new)
        token = bus.declare_alive(KEYS.learner_alive(low))
        node.poll()
        assert (node.actor.policy_epoch, node.actor.policy_version) == (low, 0)
        assert node.learner_epoch == low
        bus.put_latest(KEYS.control(), learner_control(learner, low, 1, pause=True))
        node.poll()
        assert node.paused, "the live learner's control (counter 1 < 50 of the gone one) is taken"
        bus.put_latest(KEYS.control(), learner_control(learner, low, 2, pause=False))
        node.poll()
        # The gone lineage's frames (a capture, or its last ones in flight) are not taken.
        bus.put_latest(KEYS.weights(), learner_weights(learner, 9, high, counter=60))
        bus.put_latest(KEYS.control(), learner_control(learner, high, 61, pause=True))
        node.poll()
        assert node.actor.policy_epoch == low and not node.paused
        while not node.poll() or node.actor.env_steps < 12:
            pass
        node.close()
        sent = []
        while (item := chunks.try_recv()) is not None:
            sent.append(item)
        assert sent, "the actor collected for the live learner"
        from dclpp_dist.transport.messages import TransitionSpec, decode_transitions

        spec = TransitionSpec(n_bins=3, channels=2, state_dim=8)
        check = learner.actor_check(RUN, sent[-1][0])
        last = decode_transitions(sent[-1][1], spec, key_actor_id=4, check=check)
        assert last.learner_epoch == low
    finally:
        bus.close()
