import numpy as np
import pytest

from dclpp_dist.transport import messages as m
from dclpp_dist.transport.auth import HmacKey
from dclpp_dist.transport.codec import Check, CodecError, Seal, encode
from dclpp_dist.transport.messages import (
    Control,
    Kind,
    MessageError,
    SequenceTracker,
    TransitionChunk,
    TransitionSpec,
    Weights,
    decode_control,
    decode_transitions,
    decode_weights,
    encode_control,
    encode_transitions,
    encode_weights,
)

SPEC = TransitionSpec(n_bins=90, channels=3, state_dim=8, max_transitions=100)


def make_chunk(t=5, actor_id=2, seq=0, first=0, incarnation=123, **over):
    rng = np.random.default_rng(0)
    arrays = dict(
        policy_version=np.full(t, 4),
        points=rng.random((t, 90, 3)),
        state=rng.random((t, 8)),
        action=rng.uniform(-1, 1, (t, 2)),
        next_points=rng.random((t, 90, 3)),
        next_state=rng.random((t, 8)),
        reward=rng.random(t),
        terminated=np.zeros(t, bool),
        truncated=np.zeros(t, bool),
    )
    arrays.update(over)
    return TransitionChunk.from_arrays(
        actor_id, incarnation, seq, first, arrays, episodes=[{"return": 1.5, "length": 3}]
    )


def reason_of(fn, *args, **kwargs):
    with pytest.raises(MessageError) as err:
        fn(*args, **kwargs)
    assert err.value.reason in m.MESSAGE_REASONS
    return err.value.reason


def test_transition_round_trip_with_wire_dtypes():
    chunk = make_chunk(terminated=np.array([0, 0, 0, 0, 1], bool))
    key = "dclpp/r/transitions/2"
    frame = encode_transitions(chunk, seal=Seal(HmacKey("s"), "r", key))
    back = decode_transitions(frame, SPEC, key_actor_id=2, check=Check(HmacKey("s"), "r", key))
    assert back.sender == "run"
    ids = (back.actor_id, back.incarnation, back.seq, back.first_transition_index)
    assert ids == (2, 123, 0, 0)
    assert back.n_transitions == 5 and back.episodes == ({"return": 1.5, "length": 3},)
    for name, dtype in m.TRANSITION_ARRAYS.items():
        assert getattr(back, name).dtype == np.dtype(dtype)
        np.testing.assert_array_equal(getattr(back, name), getattr(chunk, name))
    assert back.points.shape == (5, 90, 3) and back.terminated.tolist()[-1]
    assert list(back.arrays()) == list(m.TRANSITION_ARRAYS)


def test_b0_chunk_of_50_is_about_100_kb():
    assert 100_000 < len(encode_transitions(make_chunk(t=50))) < 115_000


@pytest.mark.parametrize(
    "reason,kwargs",
    [
        ("bad_shape", {"points": np.zeros((5, 90, 4))}),
        ("bad_shape", {"state": np.zeros((5, 7))}),
        ("bad_shape", {"action": np.zeros((5, 3))}),
        ("bad_shape", {"next_points": np.zeros((5, 45, 3))}),
        ("bad_shape", {"reward": np.zeros((5, 1))}),
        ("bad_shape", {"terminated": np.zeros(4, bool)}),
        ("bad_shape", {"policy_version": np.zeros(6)}),
        ("non_finite", {"reward": np.array([0, 0, np.nan, 0, 0])}),
        ("non_finite", {"points": np.full((5, 90, 3), np.inf)}),
        ("non_finite", {"next_state": np.full((5, 8), -np.inf)}),
        ("action_out_of_range", {"action": np.full((5, 2), 1.01)}),
        ("bad_version", {"policy_version": np.full(5, -2)}),
    ],
)
def test_transition_validation_reasons(reason, kwargs):
    frame = encode_transitions(make_chunk(**kwargs))
    assert reason_of(decode_transitions, frame, SPEC) == reason


def test_chunk_length_bounds():
    assert (
        reason_of(decode_transitions, encode_transitions(make_chunk(t=0)), SPEC) == "chunk_length"
    )
    assert (
        reason_of(decode_transitions, encode_transitions(make_chunk(t=101)), SPEC) == "chunk_length"
    )
    decode_transitions(encode_transitions(make_chunk(t=100)), SPEC)


def test_actor_id_must_match_the_key():
    frame = encode_transitions(make_chunk(actor_id=2))
    assert reason_of(decode_transitions, frame, SPEC, key_actor_id=3) == "actor_id_mismatch"


def _raw_transitions(meta_over=None, arrays_over=None, drop=()):
    chunk = make_chunk()
    meta = {
        "actor_id": 2,
        "incarnation": 1,
        "seq": 0,
        "first_transition_index": 0,
        "episodes": [],
        "policy_epoch": 0,
        "learner_epoch": 0,
    }
    meta.update(meta_over or {})
    arrays = {n: getattr(chunk, n) for n in m.TRANSITION_ARRAYS if n not in drop}
    arrays.update(arrays_over or {})
    return encode(Kind.TRANSITIONS, meta, arrays)


@pytest.mark.parametrize(
    "reason,frame",
    [
        ("bad_meta", _raw_transitions({"actor_id": -1})),
        ("bad_meta", _raw_transitions({"actor_id": True})),
        ("bad_meta", _raw_transitions({"seq": "0"})),
        ("bad_meta", _raw_transitions({"incarnation": 2**64})),
        ("bad_meta", _raw_transitions({"seq": 3, "first_transition_index": 2})),
        ("bad_meta", _raw_transitions({"episodes": [1]})),
        ("bad_meta", _raw_transitions({"actor_id": None})),
        ("bad_meta", _raw_transitions({"policy_epoch": None})),  # a schema-1 sender has none
        ("bad_meta", _raw_transitions({"policy_epoch": -1})),
        ("bad_meta", _raw_transitions({"learner_epoch": None})),  # a schema-2 sender has none
        ("bad_meta", _raw_transitions({"learner_epoch": 2**63})),
        ("missing_array", _raw_transitions(drop=("truncated",))),
        ("unexpected_array", _raw_transitions(arrays_over={"extra": np.zeros(5)})),
        ("bad_dtype", _raw_transitions(arrays_over={"reward": np.zeros(5, np.float64)})),
        ("bad_dtype", _raw_transitions(arrays_over={"terminated": np.zeros(5, np.uint8)})),
        ("bad_dtype", _raw_transitions(arrays_over={"policy_version": np.zeros(5, np.int32)})),
        ("wrong_kind", encode_weights(Weights(0, 0.0, False))),
    ],
)
def test_malformed_transition_frames(reason, frame):
    assert reason_of(decode_transitions, frame, SPEC) == reason


def test_message_errors_are_codec_errors():
    with pytest.raises(CodecError) as err:
        decode_transitions(b"garbage", SPEC)
    assert err.value.reason == "truncated"
    assert issubclass(MessageError, CodecError)


SHAPES = {"enc.w": (4, 3), "enc.b": (4,)}


def make_weights(**over):
    arrays = {"enc.w": np.ones((4, 3)), "enc.b": np.zeros(4)}
    arrays.update(over)
    return Weights(version=7, motion_lambda=0.25, warm_start_done=True, arrays=arrays)


def test_weights_round_trip():
    back = decode_weights(encode_weights(make_weights()), SHAPES)
    assert (back.version, back.motion_lambda, back.warm_start_done) == (7, 0.25, True)
    assert back.arrays["enc.w"].dtype == np.float32 and back.arrays["enc.w"].shape == (4, 3)
    assert decode_weights(encode_weights(make_weights())).version == 7
    lineage = Weights(
        version=3,
        motion_lambda=0.0,
        warm_start_done=False,
        arrays=make_weights().arrays,
        epoch=1_765_000_000_123,
    )
    assert decode_weights(encode_weights(lineage), SHAPES).epoch == 1_765_000_000_123


def test_chunk_carries_its_policy_epoch():
    chunk = TransitionChunk.from_arrays(2, 1, 0, 0, make_chunk().arrays(), policy_epoch=99)
    assert decode_transitions(encode_transitions(chunk), SPEC).policy_epoch == 99


@pytest.mark.parametrize(
    "reason,frame",
    [
        (
            "bad_version",
            encode(
                Kind.WEIGHTS, {"version": -1, "motion_lambda": 0.0, "warm_start_done": False}, {}
            ),
        ),
        (
            "bad_version",
            encode(
                Kind.WEIGHTS, {"version": 1.5, "motion_lambda": 0.0, "warm_start_done": False}, {}
            ),
        ),
        (
            "bad_meta",
            encode(
                Kind.WEIGHTS, {"version": 1, "motion_lambda": 1.5, "warm_start_done": False}, {}
            ),
        ),
        (
            "bad_meta",
            encode(Kind.WEIGHTS, {"version": 1, "motion_lambda": 0.5, "warm_start_done": 1}, {}),
        ),
        (
            "bad_meta",
            encode(Kind.WEIGHTS, {"version": 1, "motion_lambda": 0.5, "warm_start_done": True}, {}),
        ),  # no epoch
        (
            "bad_meta",
            encode(
                Kind.WEIGHTS,
                {"version": 1, "motion_lambda": 0.5, "warm_start_done": True, "epoch": -3},
                {},
            ),
        ),
        (
            "bad_dtype",
            encode(
                Kind.WEIGHTS,
                {
                    "version": 1,
                    "motion_lambda": 0.5,
                    "warm_start_done": True,
                    "epoch": 0,
                    "counter": 0,
                },
                {"enc.w": np.ones((4, 3)), "enc.b": np.zeros(4)},
            ),
        ),
        (
            "bad_meta",
            encode(
                Kind.WEIGHTS,
                {"version": 1, "motion_lambda": 0.5, "warm_start_done": True, "epoch": 0},
                {},
            ),
        ),  # no counter: a schema-2 sender
        ("non_finite", encode_weights(make_weights(**{"enc.b": np.array([0, np.nan, 0, 0])}))),
        ("bad_shape", encode_weights(make_weights(**{"enc.b": np.zeros(5)}))),
        ("missing_array", encode_weights(Weights(1, 0.0, False, {"enc.w": np.ones((4, 3))}))),
        ("unexpected_array", encode_weights(make_weights(extra=np.zeros(1)))),
        ("wrong_kind", encode_control(Control(False, 0, 0))),
    ],
)
def test_weights_validation_reasons(reason, frame):
    assert reason_of(decode_weights, frame, SHAPES) == reason


def test_control_round_trip_and_validation():
    c = Control(pause=True, learner_updates=10, learner_inserts=500)
    assert decode_control(encode_control(c)) == c
    done = Control(pause=True, learner_updates=10, learner_inserts=500, run_finished=True)
    assert decode_control(encode_control(done)).run_finished is True
    no_flag = encode(Kind.CONTROL, {"pause": True, "learner_updates": 0, "learner_inserts": 0}, {})
    assert reason_of(decode_control, no_flag) == "bad_meta"
    bad = encode(
        Kind.CONTROL,
        {"pause": "yes", "learner_updates": 0, "learner_inserts": 0, "run_finished": False},
        {},
    )
    assert reason_of(decode_control, bad) == "bad_meta"
    arr = encode(
        Kind.CONTROL,
        {"pause": True, "learner_updates": 0, "learner_inserts": 0, "run_finished": False},
        {"x": np.zeros(1)},
    )
    assert reason_of(decode_control, arr) == "unexpected_array"
    stamped = Control(False, 1, 2, epoch=1_765_000_000_123, counter=41)
    assert decode_control(encode_control(stamped)) == stamped
    old = {"pause": True, "learner_updates": 0, "learner_inserts": 0, "run_finished": True}
    assert reason_of(decode_control, encode(Kind.CONTROL, old, {})) == "bad_meta"  # no epoch
    counter = {**old, "epoch": 1, "counter": -1}
    assert reason_of(decode_control, encode(Kind.CONTROL, counter, {})) == "bad_meta"


def test_weights_carry_the_learners_counter():
    w = Weights(3, 0.0, False, make_weights().arrays, epoch=5, counter=17)
    assert decode_weights(encode_weights(w), SHAPES).counter == 17


def test_new_incarnations_differ():
    ids = {m.new_incarnation() for _ in range(100)}
    assert len(ids) == 100 and all(0 <= i < 2**63 for i in ids)


# ---- SequenceTracker ---------------------------------------------------------------------------


def test_in_order_stream_is_accepted_without_loss():
    tr = SequenceTracker()
    assert tr.observe(1, 9, 0, 0, 50) == (True, "new_incarnation", 0)
    assert tr.observe(1, 9, 1, 50, 50) == (True, "ok", 0)
    assert tr.observe(1, 9, 2, 100, 30) == (True, "ok", 0)
    assert tr.expected(1, 9) == (3, 130) and tr.lost_transitions == 0


def test_gap_counts_lost_transitions_exactly():
    tr = SequenceTracker()
    tr.observe(1, 9, 0, 0, 50)
    # chunks 1 (50 transitions) and 2 (a short one of 7, after an episode end) are lost
    assert tr.observe(1, 9, 3, 107, 50) == (True, "gap", 57)
    assert tr.lost_transitions == 57 and tr.lost_chunks == 2
    assert tr.observe(1, 9, 4, 157, 50) == (True, "ok", 0)


def test_duplicate_and_replay_are_rejected():
    tr = SequenceTracker()
    tr.observe(1, 9, 0, 0, 50)
    tr.observe(1, 9, 1, 50, 50)
    assert tr.observe(1, 9, 1, 50, 50) == (False, "replayed_seq", 0)
    assert tr.observe(1, 9, 0, 0, 50) == (False, "replayed_seq", 0)
    assert tr.rejected == 2 and tr.expected(1, 9) == (2, 100)


def test_restart_with_new_incarnation_is_accepted():
    tr = SequenceTracker()
    tr.observe(1, 9, 0, 0, 50)
    tr.observe(1, 9, 1, 50, 50)
    assert tr.observe(1, 10, 0, 0, 50) == (True, "new_incarnation", 0)
    assert tr.observe(2, 9, 0, 0, 50) == (True, "new_incarnation", 0)  # other actor, same id
    assert tr.observe(1, 9, 2, 100, 50) == (True, "ok", 0)  # a late chunk of the old one
    assert tr.lost_transitions == 0


def test_joining_late_is_not_loss():
    tr = SequenceTracker()
    assert tr.observe(1, 9, 40, 2000, 50) == (True, "joined_late", 0)
    assert tr.observe(1, 9, 41, 2050, 50) == (True, "ok", 0)
    assert tr.lost_transitions == 0


def test_inconsistent_index_is_rejected_and_later_counted_as_lost():
    tr = SequenceTracker()
    tr.observe(1, 9, 0, 0, 50)
    assert tr.observe(1, 9, 1, 60, 50) == (False, "inconsistent_index", 0)
    assert tr.observe(1, 9, 3, 51, 50) == (False, "inconsistent_index", 0)  # 2 chunks, 1 row
    assert tr.observe(1, 9, 2, 100, 50) == (True, "gap", 50)


def test_tracker_memory_is_bounded():
    tr = SequenceTracker(max_streams=3)
    for inc in range(5):
        tr.observe(0, inc, 0, 0, 1)
    assert tr.expected(0, 0) is None and tr.expected(0, 4) == (1, 1)


def test_a_stream_pushed_out_of_the_lru_is_refused_not_taken_again():
    tr = SequenceTracker(max_streams=2)
    tr.observe(0, 1, 0, 0, 10)
    tr.observe(0, 2, 0, 0, 10)
    tr.observe(0, 3, 0, 0, 10)  # stream (0, 1) is retired
    assert tr.expected(0, 1) is None
    # Its first chunk sent again (a replay) was accepted as `joined_late` while forgotten.
    assert tr.observe(0, 1, 0, 0, 10) == (False, "retired_stream", 0)
    assert tr.observe(0, 1, 5, 50, 10) == (False, "retired_stream", 0)
    # Streams are kept per sender: another sender's (0, 1) is its own, new stream.
    assert tr.observe(0, 1, 0, 0, 10, sender="other").accepted
    full = SequenceTracker(max_streams=1, max_retired=1)
    full.observe(0, 1, 0, 0, 10)
    full.observe(0, 2, 0, 0, 10)  # (0, 1) retired: the retired set is full
    assert full.observe(0, 3, 0, 0, 10) == (False, "too_many_streams", 0)


def test_the_dedup_state_survives_a_checkpoint_round_trip():
    import json

    tr = SequenceTracker(max_streams=2)
    for inc in (1, 2, 3):
        tr.observe(7, inc, 0, 0, 10, sender="a")
        tr.observe(7, inc, 1, 10, 10, sender="a")
    state = json.loads(json.dumps(tr.state()))  # JSON-able, as a checkpoint holds it
    resumed = SequenceTracker(max_streams=2)
    assert resumed.load_state(state) == 3
    assert resumed.observe(7, 3, 1, 10, 10, sender="a") == (False, "replayed_seq", 0)
    assert resumed.observe(7, 1, 0, 0, 10, sender="a") == (False, "retired_stream", 0)
    # The stream goes on past the checkpoint without counting the chunks the dead learner took.
    assert resumed.observe(7, 3, 5, 50, 10, sender="a") == (True, "resumed", 0)
    assert resumed.observe(7, 3, 7, 70, 10, sender="a") == (True, "gap", 10)
    assert SequenceTracker().load_state({"streams": [["a", -1, 0, 1, 1], "x"]}) == 0
    assert SequenceTracker().load_state(None) == 0


def test_control_credits_round_trip_and_an_old_frame_without_them_still_decodes():
    c = Control(False, 1, 2, epoch=3, counter=4, credits=(m.Credit(7, 2**63 - 1, 12),))
    assert decode_control(encode_control(c)) == c
    assert decode_control(encode_control(c)).credits[0].granted_seq == 12
    none = Control(False, 1, 2, epoch=3, counter=4, credits=())
    assert decode_control(encode_control(none)).credits == ()
    assert decode_control(encode_control(Control(False, 1, 2, epoch=3))).credits is None
    fleet = tuple(m.Credit(i, 2**64 - 1 - i, 2**63 - 1 - i) for i in range(300))
    assert decode_control(encode_control(Control(False, 1, 2, credits=fleet))).credits == fleet
    old = {
        "pause": False,
        "learner_updates": 0,
        "learner_inserts": 0,
        "run_finished": False,
        "epoch": 1,
        "counter": 0,
    }
    assert decode_control(encode(Kind.CONTROL, old, {})).credits is None  # no information


@pytest.mark.parametrize(
    "credits",
    [
        None,  # present but null
        {"7": [1, 2]},
        [[7, 1]],
        [[7, 1, 2, 3]],
        [[7, 1, -1]],
        [[7, -1, 2]],
        [[-7, 1, 2]],
        [[7, 1, True]],
        [[False, 1, 2]],
        [[7, 1.0, 2]],
        [[7, "1", 2]],
        [[7, 1, 2**63]],
        [[7, 2**64, 2]],
        [7, 1, 2],
        [[1, 2, 3]] * 300 + [[7, 1, True]],  # the one bad entry after many good ones
        [[7, 1, 2]] * (m.MAX_CREDITS + 1),
    ],
)
def test_hostile_control_credits_are_refused_with_a_reason(credits):
    meta = {
        "pause": False,
        "learner_updates": 0,
        "learner_inserts": 0,
        "run_finished": False,
        "epoch": 1,
        "counter": 0,
        "credits": credits,
    }
    assert reason_of(decode_control, encode(Kind.CONTROL, meta, {})) == "bad_meta"


def test_the_tracker_names_the_newest_stream_of_each_actor_id():
    t = SequenceTracker()
    assert t.newest(2) is None
    t.observe(2, 10, 0, 0, 5)
    t.observe(2, 10, 1, 5, 5)
    assert t.newest(2) == (10, 2)
    t.observe(2, 11, 0, 0, 5)  # a restarted actor: its new incarnation is the newest
    assert t.newest(2) == (11, 1)
    t.observe(2, 10, 2, 10, 5, sender="other host")  # streams are per sender: joined late
    assert t.newest(2) == (10, 3)
    restored = SequenceTracker()
    restored.load_state(t.state())  # a resumed learner grants from its checkpoint's view
    assert restored.newest(2) == (10, 3)
