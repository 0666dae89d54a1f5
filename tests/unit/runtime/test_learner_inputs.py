"""What reaches the learner from the network cannot crash it: statuses, liveliness and keys.

Every case is a message anyone who can reach the learner's endpoint can send. Each must be
counted in `messages_rejected` under its reason (or, for liveliness, ignored), and `poll()` must
never raise. A status of a real stream with a bad field must not move the loss count.
"""

from __future__ import annotations

import json

import pytest

from dclpp_dist.runtime.status import StatusPublisherState, encode_status
from tests.unit.runtime.test_learner_node import _node_for_fake_actors

pytestmark = pytest.mark.usefixtures("one_torch_thread")

HUGE_ID = "9" * 5000
"""int() of more than 4300 digits raises a plain ValueError (Python >= 3.11)."""


def actor_status(actor_id: int = 1, **over) -> dict:
    fields = dict(
        env_steps=10,
        env_steps_per_s=1.0,
        episodes=0,
        policy_version=-1,
        transitions_sent=10,
        mode="pid",
        incarnation=7,
    )
    fields.update(over)
    return StatusPublisherState("utd", "actor", actor_id).message(**fields)


def without(status: dict, name: str) -> dict:
    return {k: v for k, v in status.items() if k != name}


def deep(n: int) -> bytes:
    return b"[" * n + b"]" * n


BAD_STATUSES = [
    # (case, key tail, payload, reason)
    ("id is text", "actor/1", encode_status(actor_status(id="x")), "bad_status"),
    ("only an id", "actor/1", json.dumps({"id": "x"}).encode(), "unknown_schema"),
    ("not JSON", "actor/1", b"\xff\xfe not json", "bad_json"),
    ("a JSON list", "actor/1", b"[1, 2]", "bad_json"),
    ("nested past the recursion limit", "actor/1", deep(30_000), "bad_json"),
    ("oversized", "actor/1", b" " * (1 << 20), "oversized"),
    ("sent as text", "actor/1", encode_status(actor_status(transitions_sent="9")), "bad_status"),
    ("sent negative", "actor/1", encode_status(actor_status(transitions_sent=-5)), "bad_status"),
    ("sent 2^70", "actor/1", encode_status(actor_status(transitions_sent=2**70)), "bad_status"),
    ("sent true", "actor/1", encode_status(actor_status(transitions_sent=True)), "bad_status"),
    ("incarnation float", "actor/1", encode_status(actor_status(incarnation=1.5)), "bad_status"),
    ("mode missing", "actor/1", encode_status(without(actor_status(), "mode")), "bad_status"),
    ("mode null", "actor/1", encode_status(actor_status(mode=None)), "bad_status"),
    ("time NaN", "actor/1", encode_status(actor_status(time=float("nan"))), "bad_status"),
    ("another id than the key's", "actor/1", encode_status(actor_status(2)), "key_mismatch"),
    ("another run", "actor/1", encode_status(actor_status(run_id="other")), "key_mismatch"),
    ("a role as the body's", "actor/1", encode_status(actor_status(role="critic")), "bad_status"),
    ("id past 2^63 in the key", f"actor/{HUGE_ID}", encode_status(actor_status()), "bad_key"),
    ("unknown role in the key", "critic/1", encode_status(actor_status()), "bad_key"),
]


def test_every_bad_status_is_counted_by_reason_and_never_raises(tmp_path):
    node, bus = _node_for_fake_actors(tmp_path)
    node.ledger.grace_s = 0.0
    expected: dict[str, int] = {}
    try:
        for _case, tail, payload, reason in BAD_STATUSES:
            bus.put(f"dclpp/utd/status/{tail}", payload)
            expected[reason] = expected.get(reason, 0) + 1
            node._ledger_time = float("-inf")  # read the statuses in this poll
            node.poll()
        assert dict(node.rejected_by_reason) == expected
        assert node.messages_rejected == len(BAD_STATUSES)
        assert node.transitions_lost == 0
        # A valid one is still taken (the ledger holds its stream).
        bus.put("dclpp/utd/status/actor/1", encode_status(actor_status()))
        node._ledger_time = float("-inf")
        node.poll()
        assert node.messages_rejected == len(BAD_STATUSES)
        assert dict(node.ledger._sent) == {(1, 7, ""): 10}
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_a_status_on_the_learners_own_key_is_not_an_input(tmp_path):
    node, bus = _node_for_fake_actors(tmp_path)
    try:
        bus.put("dclpp/utd/status/learner/0", b"garbage")
        node._ledger_time = float("-inf")
        node.poll()
        assert node.messages_rejected == 0
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_liveliness_and_transition_keys_with_huge_ids_are_refused_not_raised(tmp_path):
    node, bus = _node_for_fake_actors(tmp_path)
    tokens = [
        bus.declare_alive(f"dclpp/utd/alive/actor/{HUGE_ID}"),
        bus.declare_alive("dclpp/utd/alive/actor/18446744073709551616"),  # 2^64
        bus.declare_alive("dclpp/utd/alive/actor/x"),
        bus.declare_alive("dclpp/utd/alive/actor/3"),
        bus.declare_alive("dclpp/utd/alive/actor/4/0a1b"),
        bus.declare_alive("dclpp/utd/alive/actor/5/NOT-A-HOLDER"),
        bus.declare_alive("dclpp/utd/alive/actor/6/a/b"),
    ]
    try:
        assert node.update_membership() == {3, 4}
        bus.put(f"dclpp/utd/transitions/{HUGE_ID}", b"any frame")
        node.poll()
        assert dict(node.rejected_by_reason) == {"bad_key": 1}
    finally:
        for token in tokens:
            token.close()
        node.close(final_checkpoint=False)
        bus.close()


def test_the_statuses_real_nodes_publish_pass_every_check(tmp_path):
    from dclpp_dist.runtime.status import read_status
    from tests.unit.runtime.test_actor_node import make

    node, bus = _node_for_fake_actors(tmp_path)
    abus, actor, _ = make()
    try:
        message = node.publish_status()
        assert read_status(encode_status(message)) == message
        actor.publish_status()
        m = StatusPublisherState("node", "actor", 4).message(**actor.status_fields())
        assert read_status(encode_status(m))["incarnation"] == actor.incarnation
    finally:
        actor.close()
        abus.close()
        node.close(final_checkpoint=False)
        bus.close()
