"""Hostile frames on a real learner's transitions keys: each rejected, counted by reason, none stored.

No actor runs: the test is the only sender, so the learner's counters must match it exactly.
"""

from __future__ import annotations

import collections
import json
import re
import time
from dataclasses import replace

import numpy as np
import pytest

from dclpp_dist.transport import codec
from dclpp_dist.transport.auth import Credentials
from dclpp_dist.transport.messages import (
    Kind,
    TransitionChunk,
    TransitionSpec,
    Weights,
    decode_transitions,
    encode_transitions,
    encode_weights,
)
from tests.conftest import _free_port
from tests.runtime_helpers import TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow

RUN_ID = "hostile"
T = 10  # TINY's transport.chunk_transitions
SPEC = TransitionSpec(n_bins=90, channels=3, state_dim=8)  # variant b0
REJECTED_LINE = re.compile(r"rejected message on (\S+): (\w+)(?: \(and \d+ more[^)]*\))?$", re.M)


def make_chunk(seq: int, actor_id: int = 0, incarnation: int = 12345) -> TransitionChunk:
    """A valid chunk of T transitions of the right shapes for b0."""
    rng = np.random.default_rng(seq)
    points = rng.uniform(0.0, 1.0, (T, SPEC.n_bins, SPEC.channels)).astype(np.float32)
    state = rng.uniform(-1.0, 1.0, (T, SPEC.state_dim)).astype(np.float32)
    return TransitionChunk(
        actor_id=actor_id,
        incarnation=incarnation,
        seq=seq,
        first_transition_index=seq * T,
        policy_version=np.full(T, -1, np.int64),
        points=points,
        state=state,
        action=rng.uniform(-1.0, 1.0, (T, 2)).astype(np.float32),
        next_points=points[::-1].copy(),
        next_state=state[::-1].copy(),
        reward=rng.normal(size=T).astype(np.float32),
        terminated=np.zeros(T, bool),
        truncated=np.zeros(T, bool),
    )


def raw_frame(chunk: TransitionChunk, **arrays: np.ndarray) -> bytes:
    """The frame of `chunk` with some arrays replaced as they are (dtype kept, unlike encode_*)."""
    meta = {
        "actor_id": chunk.actor_id,
        "incarnation": chunk.incarnation,
        "seq": chunk.seq,
        "first_transition_index": chunk.first_transition_index,
        "episodes": [],
        "policy_epoch": 0,
        "learner_epoch": 0,
    }
    return codec.encode(Kind.TRANSITIONS, meta, {**chunk.arrays(), **arrays})


def with_array(chunk: TransitionChunk, name: str, fn) -> TransitionChunk:
    array = getattr(chunk, name).copy()
    fn(array)
    return replace(chunk, **{name: array})


def hostile_frames() -> list[tuple[str, str, bytes, str]]:
    """(case, key suffix, payload, the learner's expected reason) of every bad frame."""
    bad = make_chunk(seq=7)  # right stream, plausible seq: only its defect gets it rejected
    good = encode_transitions(bad)
    rng = np.random.default_rng(0)
    patched_schema = bytearray(good)
    patched_schema[4] = codec.SCHEMA_VERSION + 1
    tagged = encode_transitions(
        bad, seal=Credentials(secret=b"some-other-run-secret").seal(RUN_ID, "dclpp/x")
    )
    old_build = bytearray(good)
    old_build[4] = 2  # a process of the build before seals
    return [
        ("empty", "0", b"", "truncated"),
        ("truncated header", "0", good[:10], "truncated"),
        ("truncated data", "0", good[: len(good) // 2], "truncated"),
        ("random bytes", "0", rng.bytes(512), "bad_magic"),
        (
            "garbage after a valid header",
            "0",
            good[: codec.HEADER_BYTES] + rng.bytes(len(good) - codec.HEADER_BYTES),
            "bad_json",
        ),
        ("unknown schema version", "0", bytes(patched_schema), "unknown_schema"),
        ("a frame of an older build", "0", bytes(old_build), "old_schema"),
        (
            "weights on the transitions key",
            "0",
            encode_weights(
                Weights(
                    version=1,
                    motion_lambda=0.5,
                    warm_start_done=False,
                    arrays={"w": np.zeros(3, np.float32)},
                )
            ),
            "wrong_kind",
        ),
        (
            "negative seq",
            "0",
            codec.encode(
                Kind.TRANSITIONS,
                {
                    "actor_id": 0,
                    "incarnation": 1,
                    "seq": -1,
                    "first_transition_index": 0,
                    "episodes": [],
                },
                bad.arrays(),
            ),
            "bad_meta",
        ),
        ("points of 45 bins", "0", raw_frame(bad, points=bad.points[:, ::2]), "bad_shape"),
        (
            "points of 4 channels",
            "0",
            raw_frame(bad, next_points=np.zeros((T, SPEC.n_bins, 4), np.float32)),
            "bad_shape",
        ),
        ("state as float64", "0", raw_frame(bad, state=bad.state.astype(np.float64)), "bad_dtype"),
        ("terminated as uint8", "0", raw_frame(bad, terminated=np.zeros(T, np.uint8)), "bad_dtype"),
        ("an extra array", "0", raw_frame(bad, evil=np.zeros(T, np.float32)), "unexpected_array"),
        (
            "NaN reward",
            "0",
            encode_transitions(with_array(bad, "reward", lambda a: a.__setitem__(3, np.nan))),
            "non_finite",
        ),
        (
            "Inf in next_points",
            "0",
            encode_transitions(
                with_array(bad, "next_points", lambda a: a.__setitem__((0, 5, 1), np.inf))
            ),
            "non_finite",
        ),
        (
            "action outside [-1, 1]",
            "0",
            encode_transitions(with_array(bad, "action", lambda a: a.__setitem__((2, 0), 3.0))),
            "action_out_of_range",
        ),
        ("oversized", "0", codec.MAGIC + bytes(codec.MAX_BYTES), "oversized"),
        (
            "another actor's id",
            "0",
            encode_transitions(replace(bad, actor_id=1)),
            "actor_id_mismatch",
        ),
        ("tagged, but the learner has no secret", "0", tagged, "unexpected_tag"),
        ("non-numeric key", "abc", good, "bad_key"),
        ("non-canonical key", "07", good, "bad_key"),
    ]


@pytest.fixture(scope="module")
def learner(tmp_path_factory):
    """A real learner process (no secret, no actor) and a status watcher on it."""
    tmp = tmp_path_factory.mktemp("hostile")
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    log_path = tmp / "learner.log"
    proc = spawn_cli(
        [
            "learner",
            "--listen",
            endpoint,
            "--run-dir",
            str(tmp / "run"),
            "--run-id",
            RUN_ID,
            "--env-steps",
            "1000000",
            *TINY,
        ],
        log_path,
        prefix=["env", "-u", "DCLPP_SECRET"],
    )
    watcher = StatusWatcher(endpoint, RUN_ID)
    try:
        assert watcher.wait_for(lambda w: w.learner is not None, 90), log_path.read_text()
        yield proc, watcher, log_path
    finally:
        watcher.close()
        kill_group(proc)


def put(watcher: StatusWatcher, suffix: str, payload: bytes) -> None:
    key = f"dclpp/{RUN_ID}/transitions/{suffix}"
    deadline = time.monotonic() + 10
    while not watcher.bus.has_subscribers(key) and time.monotonic() < deadline:
        time.sleep(0.05)
    watcher.bus.put(key, payload)


def test_hostile_transitions_are_rejected_counted_and_never_stored(learner):
    proc, w, log_path = learner
    cases = hostile_frames()
    for case, suffix, payload, reason in cases:  # the fixtures themselves are what they claim
        if suffix == "0":
            with pytest.raises(codec.CodecError) as err:
                decode_transitions(payload, SPEC, key_actor_id=0)
            assert err.value.reason == reason, case
    valid = [make_chunk(seq) for seq in range(3)]
    # Valid chunks interleaved with the bad ones; two replays of already accepted seqs.
    sends = [("0", encode_transitions(valid[0]), None)]
    sends += [(s, p, r) for _, s, p, r in cases[:10]]
    sends += [
        ("0", encode_transitions(valid[1]), None),
        ("0", encode_transitions(valid[1]), "replayed_seq"),
    ]
    sends += [(s, p, r) for _, s, p, r in cases[10:]]
    sends += [
        ("0", encode_transitions(valid[2]), None),
        ("0", encode_transitions(valid[0]), "replayed_seq"),
    ]
    for suffix, payload, _ in sends:
        put(w, suffix, payload)
    expected = collections.Counter(r for _, _, r in sends if r is not None)
    n_bad, n_valid = sum(expected.values()), T * len(valid)

    def settled(w):
        m = w.learner
        return m["messages_rejected"] >= n_bad and m["env_steps"] >= n_valid

    assert w.wait_for(settled, 30), json.dumps(w.learner)
    w.pump(1.5)  # a later status would show anything counted late
    m = w.learner
    assert m["messages_rejected"] == n_bad, m
    assert m["rejected_by_reason"] == dict(expected), m
    assert m["env_steps"] == n_valid and m["replay_size"] == n_valid, m
    assert m["transitions_lost"] == 0 and m["updates"] == 0, m
    assert proc.poll() is None and time.time() - m["time"] < 3.0, "the learner died"

    text = log_path.read_text()
    logged = collections.Counter(reason for _, reason in REJECTED_LINE.findall(text))
    # One line per reason per period (the counters above count every one).
    assert set(logged) == set(expected) and max(logged.values()) == 1, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    # No secret: exactly one warning that the run is unauthenticated.
    assert text.count("messages are not authenticated") == 1, text[-3000:]


def test_hostile_statuses_are_counted_and_the_learner_lives_on(learner):
    """`{"id": "x"}` on status/actor/1 made the learner's poll raise and the process exit 1."""
    from dclpp_dist.runtime.status import StatusPublisherState, encode_status

    proc, w, log_path = learner
    assert w.wait_for(lambda w: w.learner is not None, 30)
    before = collections.Counter(w.learner["rejected_by_reason"])
    fields = dict(
        env_steps=1,
        env_steps_per_s=0.0,
        episodes=0,
        policy_version=-1,
        transitions_sent=1,
        mode="pid",
        incarnation=5,
    )
    status = StatusPublisherState(RUN_ID, "actor", 1).message(**fields)
    sends = [
        (json.dumps({"id": "x"}).encode(), "unknown_schema"),
        (encode_status({**status, "id": "x"}), "bad_status"),
        (encode_status({**status, "transitions_sent": "1e9"}), "bad_status"),
        (b"\xff not json", "bad_json"),
    ]
    key = f"dclpp/{RUN_ID}/status/actor/1"
    for payload, _ in sends:
        w.bus.put(key, payload)
    expected = before + collections.Counter(reason for _, reason in sends)

    def counted(w):
        return collections.Counter(w.learner["rejected_by_reason"]) == expected

    assert w.wait_for(counted, 30), json.dumps(w.learner)
    w.pump(1.5)
    assert proc.poll() is None and time.time() - w.learner["time"] < 3.0, "the learner died"
    assert "Traceback" not in log_path.read_text()
