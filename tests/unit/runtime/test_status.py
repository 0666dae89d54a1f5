import json

import pytest

from dclpp_dist.runtime.status import (
    ACTOR_FIELDS,
    COMMON_FIELDS,
    LEARNER_FIELDS,
    RateMeter,
    StatusPublisherState,
    decode_status,
    encode_status,
    format_table,
)


def actor_fields(**over):
    f = dict(
        env_steps=10,
        env_steps_per_s=5.0,
        episodes=1,
        policy_version=-1,
        transitions_sent=10,
        mode="pid",
    )
    f.update(over)
    return f


def learner_fields():
    return dict(
        updates=3,
        updates_per_s=1.5,
        env_steps=100,
        transitions_per_s=9.0,
        replay_size=100,
        policy_version=2,
        actors_alive=2,
        transitions_lost=0,
        messages_rejected=1,
        utd_ratio=0.03,
        policy_lag_mean=0.5,
    )


def test_message_has_every_contract_field_and_round_trips():
    s = StatusPublisherState(run_id="r1", role="actor", id=3)
    m = s.message(**actor_fields())
    assert set(COMMON_FIELDS + ACTOR_FIELDS) <= set(m)
    assert m["schema"] == 1 and m["role"] == "actor" and m["id"] == 3
    assert decode_status(encode_status(m)) == json.loads(encode_status(m))


def test_missing_role_field_is_refused():
    s = StatusPublisherState(run_id="r1", role="learner", id=0)
    with pytest.raises(ValueError):
        s.message(updates=1)
    assert set(LEARNER_FIELDS) <= set(s.message(**learner_fields()))


@pytest.mark.parametrize(
    "payload",
    [
        b"\xff\xfe",
        b"[]",
        b"{}",
        b'{"schema": 2, "role": "actor"}',
        b'{"schema": 1, "role": "nobody"}',
    ],
)
def test_decode_rejects_garbage(payload):
    assert decode_status(payload) is None


def test_table_lists_rows_and_totals():
    a = StatusPublisherState(run_id="r", role="actor", id=0).message(**actor_fields(env_steps=7))
    b = StatusPublisherState(run_id="r", role="actor", id=1).message(**actor_fields(env_steps=5))
    lr = StatusPublisherState(run_id="r", role="learner", id=0).message(**learner_fields())
    text = format_table({"a0": a, "a1": b, "l": lr})
    assert "env_steps 12" in text and "2 actors" in text and "updates 3" in text


def test_rate_meter():
    r = RateMeter(window_s=10)
    r.update(0, now=0.0)
    assert r.update(50, now=5.0) == pytest.approx(10.0)
