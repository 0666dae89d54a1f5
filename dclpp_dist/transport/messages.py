"""Typed messages on top of the codec: transition chunks, weights, control; validation.

Transitions are a stream: each chunk carries (actor_id, incarnation, seq, first_transition_index)
so that `SequenceTracker` can reject replays and count lost transitions exactly; a sealed chunk
also names the learner epoch it is sent to (`learner_epoch`), so that a restarted learner
refuses what was captured before. Weights are state: the newest wins, ordered by (`epoch`,
`version`), the epoch naming the learner incarnation. Weights and control carry the learner's
`counter` (one per learner incarnation, increasing with every frame it sends), so a receiver
can refuse a captured control message sent again. Every transition carries the policy version
that produced it (-1: the warm-start expert). Decoding validates; a bad message raises
`MessageError(reason)`, a CodecError, so one `except CodecError as e: rejected[e.reason] += 1`
covers both layers. Seals (`seal=` / `check=`) are the codec's; status payloads belong to
`dclpp_dist.runtime.status`.

Example:
    >>> spec = TransitionSpec(n_bins=90, channels=3)
    >>> frame = encode_transitions(chunk, seal=creds.seal(run_id, key))          # actor
    >>> chunk = decode_transitions(frame, spec, key_actor_id=keys.parse_transitions(key),
    ...                            check=creds.actor_check(run_id, key))         # learner
"""

from __future__ import annotations

import enum
import secrets
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from dclpp_dist.transport.codec import (
    ALIGN,
    HEADER_BYTES,
    MAX_BYTES,
    MAX_META_BYTES,
    MAX_SENDER_CHARS,
    TAG_BYTES,
    Check,
    CodecError,
    Message,
    Seal,
    decode,
    encode,
)


class Kind(enum.IntEnum):
    """Message kind codes of the frame header."""

    TRANSITIONS = 1
    WEIGHTS = 2
    CONTROL = 3


class MessageError(CodecError):
    """A well-formed frame whose content is invalid; `reason` is machine-readable."""


MESSAGE_REASONS = (
    "wrong_kind",
    "bad_meta",
    "missing_array",
    "unexpected_array",
    "bad_dtype",
    "bad_shape",
    "chunk_length",
    "non_finite",
    "action_out_of_range",
    "bad_version",
    "actor_id_mismatch",
    "stale_epoch",
    "replayed",
    "retired_stream",
    "too_many_streams",
)
"""Every `MessageError.reason` this module raises (on top of codec.REASONS)."""

TRANSITION_ARRAYS = {
    "policy_version": np.int64,
    "points": np.float32,
    "state": np.float32,
    "action": np.float32,
    "next_points": np.float32,
    "next_state": np.float32,
    "reward": np.float32,
    "terminated": np.bool_,
    "truncated": np.bool_,
}
"""Array name -> wire dtype of a transition chunk; every array has T rows."""
MAX_INCARNATION = 2**64 - 1
MAX_EPOCH = 2**63 - 1
MAX_COUNTER = 2**63 - 1
MAX_SEQ = 2**63 - 1
MAX_CREDITS = 65_536
"""Most entries of `Control.credits` a decoder takes (one per live actor)."""


@dataclass(frozen=True)
class TransitionSpec:
    """What a learner expects of every transition chunk."""

    n_bins: int = 90
    """Angular bins of `points` (second axis)."""
    channels: int = 3
    """Point-feature channels C of `points` (third axis)."""
    state_dim: int = 8
    """Length of the state vector."""
    action_dim: int = 2
    """Length of the action vector, each entry in [-1, 1]."""
    max_transitions: int = 10_000
    """Largest chunk T accepted."""

    def max_frame_bytes(self) -> int:
        """The largest frame a valid chunk of this spec can be [bytes]: header, the largest
        metadata, `max_transitions` rows of every array (each padded), the largest seal. Larger
        frames are refused as `oversized` before their seal is hashed or verified."""
        row = {
            "points": self.n_bins * self.channels,
            "next_points": self.n_bins * self.channels,
            "state": self.state_dim,
            "next_state": self.state_dim,
            "action": self.action_dim,
        }
        data = sum(
            self.max_transitions * row.get(name, 1) * np.dtype(dtype).itemsize + ALIGN
            for name, dtype in TRANSITION_ARRAYS.items()
        )
        seal = 2 + MAX_SENDER_CHARS + max(TAG_BYTES.values())
        return min(MAX_BYTES, HEADER_BYTES + MAX_META_BYTES + ALIGN + data + seal)


@dataclass(frozen=True)
class TransitionChunk:
    """T consecutive transitions of one actor; arrays are (T, ...) as in TRANSITION_ARRAYS.

    Decoded chunks hold read-only views of the received frame: copy before changing them.
    """

    actor_id: int
    incarnation: int
    """Random 64-bit id of this actor process; a restarted actor starts seq at 0 again."""
    seq: int
    """Chunk number of this incarnation: 0, 1, 2, ..."""
    first_transition_index: int
    """Transitions this incarnation sent before this chunk."""
    policy_version: np.ndarray
    """(T,) int64 weights version that chose each action (-1 for the warm-start expert)."""
    points: np.ndarray
    """(T, n_bins, C) float32 observation points."""
    state: np.ndarray
    """(T, state_dim) float32."""
    action: np.ndarray
    """(T, action_dim) float32 normalised action in [-1, 1]."""
    next_points: np.ndarray
    """(T, n_bins, C) float32; the true next observation, also on truncation."""
    next_state: np.ndarray
    """(T, state_dim) float32."""
    reward: np.ndarray
    """(T,) float32."""
    terminated: np.ndarray
    """(T,) bool."""
    truncated: np.ndarray
    """(T,) bool."""
    episodes: tuple[dict[str, Any], ...] = ()
    """JSON summaries of the episodes that ended in this chunk (e.g. return, length, outcome)."""
    policy_epoch: int = 0
    """Learner epoch (lineage) of the weights behind `policy_version`; one per chunk."""
    learner_epoch: int = 0
    """Epoch of the learner this chunk is sent to (the newest the actor heard); a sealed chunk
    is accepted by that learner incarnation only."""
    sender: str = ""
    """Who sealed it (set by decoding; "" when unsealed): streams are kept apart by sender."""

    @property
    def n_transitions(self) -> int:
        return int(self.reward.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays by name (keys of TRANSITION_ARRAYS), e.g. for a replay buffer."""
        return {name: getattr(self, name) for name in TRANSITION_ARRAYS}

    @classmethod
    def from_arrays(
        cls,
        actor_id: int,
        incarnation: int,
        seq: int,
        first_transition_index: int,
        arrays: Mapping[str, np.ndarray],
        episodes: Any = (),
        policy_epoch: int = 0,
        learner_epoch: int = 0,
    ) -> TransitionChunk:
        """A chunk from a dict holding every name of TRANSITION_ARRAYS (cast to wire dtypes)."""
        missing = [n for n in TRANSITION_ARRAYS if n not in arrays]
        if missing:
            raise _fail("missing_array", ", ".join(missing))
        return cls(
            actor_id=actor_id,
            incarnation=incarnation,
            seq=seq,
            first_transition_index=first_transition_index,
            episodes=tuple(episodes),
            policy_epoch=policy_epoch,
            learner_epoch=learner_epoch,
            **_cast(arrays),
        )


def _cast(arrays: Mapping[str, np.ndarray]) -> dict[str, Any]:
    return {n: np.asarray(arrays[n], dtype=d) for n, d in TRANSITION_ARRAYS.items()}


@dataclass(frozen=True)
class Weights:
    """Policy weights broadcast by the learner."""

    version: int
    """Learner weights version, >= 0, increasing."""
    motion_lambda: float
    """Motion factor lambda in [0, 1] that goes with these weights."""
    warm_start_done: bool
    """Whether actors should stop using the warm-start expert."""
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    """Parameter name -> float32 array."""
    epoch: int = 0
    """Lineage of the learner incarnation that made them: a resumed learner starts a higher
    epoch, and (epoch, version) orders weights, so actors adopt its lower versions at once."""
    counter: int = 0
    """The learner's frame counter when it sent them (see `Control.counter`)."""


@dataclass(frozen=True)
class Control:
    """Learner -> actors: pause or resume collection, with the learner's counters."""

    pause: bool
    learner_updates: int
    """SAC updates done so far."""
    learner_inserts: int
    """Transitions inserted into replay so far."""
    run_finished: bool = False
    """The learner reached the run's env-step target and left: actors may exit."""
    epoch: int = 0
    """The learner incarnation that sent it (`Weights.epoch`)."""
    counter: int = 0
    """Frames this learner incarnation sent before it: (epoch, counter) only grows, so a
    receiver refuses a copy of an older control message."""
    credits: tuple[Credit, ...] | None = None
    """Ingest credits: stream (actor_id, incarnation) may send chunks with seq < granted_seq.
    None: a learner that grants none (an older build); a stream not listed keeps what it had."""


class Credit(NamedTuple):
    """One entry of `Control.credits` (on the wire: [actor_id, incarnation, granted_seq])."""

    actor_id: int
    incarnation: int
    granted_seq: int


def new_incarnation() -> int:
    """A fresh random 63-bit incarnation id for an actor process."""
    # Deliberately not from the run seed: a restarted actor with the same seed needs a new id.
    return secrets.randbits(63)


def _fail(reason: str, detail: str = "") -> MessageError:
    return MessageError(reason, detail)


def _message(payload: bytes, kind: Kind, check: Check | None, max_bytes: int) -> Message:
    msg = decode(payload, check=check, max_bytes=max_bytes)
    if msg.kind != kind:
        raise _fail("wrong_kind", f"kind {msg.kind}, expected {int(kind)} ({kind.name})")
    return msg


def _int(meta: Mapping[str, Any], name: str, low: int = 0, high: int | None = None) -> int:
    value = meta.get(name)
    if (
        isinstance(value, bool)
        or not isinstance(value, int)
        or value < low
        or (high is not None and value > high)
    ):
        raise _fail("bad_meta", f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return value


def _bool(meta: Mapping[str, Any], name: str) -> bool:
    value = meta.get(name)
    if not isinstance(value, bool):
        raise _fail("bad_meta", f"{name} must be true or false, got {value!r}")
    return value


# ---- transitions -------------------------------------------------------------------------------


def encode_transitions(chunk: TransitionChunk, seal: Seal | None = None) -> bytes:
    """The frame of `chunk`, arrays cast to their wire dtypes (no validation: the learner does)."""
    meta = {
        "actor_id": chunk.actor_id,
        "incarnation": chunk.incarnation,
        "seq": chunk.seq,
        "first_transition_index": chunk.first_transition_index,
        "episodes": list(chunk.episodes),
        "policy_epoch": chunk.policy_epoch,
        "learner_epoch": chunk.learner_epoch,
    }
    arrays = {
        name: np.asarray(getattr(chunk, name), dtype=dtype)
        for name, dtype in TRANSITION_ARRAYS.items()
    }
    return encode(Kind.TRANSITIONS, meta, arrays, seal=seal)


def decode_transitions(
    payload: bytes,
    spec: TransitionSpec,
    *,
    key_actor_id: int | None = None,
    check: Check | None = None,
    max_bytes: int = MAX_BYTES,
) -> TransitionChunk:
    """The validated chunk in `payload`; `key_actor_id` is the id parsed from the sample's key."""
    msg = _message(payload, Kind.TRANSITIONS, check, max_bytes)
    meta = msg.meta
    actor_id = _int(meta, "actor_id")
    seq = _int(meta, "seq")
    first = _int(meta, "first_transition_index", low=seq)
    episodes = meta.get("episodes", [])
    if not isinstance(episodes, list) or not all(isinstance(e, dict) for e in episodes):
        raise _fail("bad_meta", "episodes must be a list of objects")
    chunk = TransitionChunk(
        actor_id=actor_id,
        incarnation=_int(meta, "incarnation", high=MAX_INCARNATION),
        seq=seq,
        first_transition_index=first,
        episodes=tuple(episodes),
        policy_epoch=_int(meta, "policy_epoch", high=MAX_EPOCH),
        learner_epoch=_int(meta, "learner_epoch", high=MAX_EPOCH),
        sender=msg.sender,
        **_arrays(msg.arrays, TRANSITION_ARRAYS),
    )
    validate_transitions(chunk, spec, key_actor_id=key_actor_id)
    return chunk


def _arrays(arrays: Mapping[str, np.ndarray], dtypes: Mapping[str, Any]) -> dict[str, np.ndarray]:
    missing = [n for n in dtypes if n not in arrays]
    if missing:
        raise _fail("missing_array", ", ".join(missing))
    extra = [n for n in arrays if n not in dtypes]
    if extra:
        raise _fail("unexpected_array", ", ".join(extra))
    return {n: arrays[n] for n in dtypes}


def validate_transitions(
    chunk: TransitionChunk, spec: TransitionSpec, *, key_actor_id: int | None = None
) -> None:
    """None, or MessageError naming the first problem of `chunk` against `spec`."""
    if key_actor_id is not None and chunk.actor_id != key_actor_id:
        raise _fail("actor_id_mismatch", f"meta says {chunk.actor_id}, key says {key_actor_id}")
    for name, dtype in TRANSITION_ARRAYS.items():
        array = getattr(chunk, name)
        if not isinstance(array, np.ndarray) or array.dtype != np.dtype(dtype):
            raise _fail("bad_dtype", f"{name} must be {np.dtype(dtype).name}")
    n = chunk.reward.shape[0] if chunk.reward.ndim == 1 else -1
    if n == -1:
        raise _fail("bad_shape", f"reward must be (T,), got {chunk.reward.shape}")
    if not 1 <= n <= spec.max_transitions:
        raise _fail("chunk_length", f"T = {n}, expected 1..{spec.max_transitions}")
    expected = {
        "policy_version": (n,),
        "points": (n, spec.n_bins, spec.channels),
        "state": (n, spec.state_dim),
        "action": (n, spec.action_dim),
        "next_points": (n, spec.n_bins, spec.channels),
        "next_state": (n, spec.state_dim),
        "reward": (n,),
        "terminated": (n,),
        "truncated": (n,),
    }
    for name, shape in expected.items():
        if getattr(chunk, name).shape != shape:
            raise _fail("bad_shape", f"{name} is {getattr(chunk, name).shape}, expected {shape}")
    for name in ("points", "state", "action", "next_points", "next_state", "reward"):
        if not np.isfinite(getattr(chunk, name)).all():
            raise _fail("non_finite", name)
    if np.abs(chunk.action).max() > 1.0:
        raise _fail("action_out_of_range", "actions must lie in [-1, 1]")
    if chunk.policy_version.min() < -1:
        raise _fail("bad_version", "policy_version must be >= -1 (-1: the expert)")


# ---- weights -----------------------------------------------------------------------------------


def encode_weights(weights: Weights, seal: Seal | None = None) -> bytes:
    """The frame of `weights`, parameters cast to float32."""
    meta = {
        "version": weights.version,
        "motion_lambda": float(weights.motion_lambda),
        "warm_start_done": bool(weights.warm_start_done),
        "epoch": weights.epoch,
        "counter": weights.counter,
    }
    arrays = {name: np.asarray(a, dtype=np.float32) for name, a in weights.arrays.items()}
    return encode(Kind.WEIGHTS, meta, arrays, seal=seal)


def decode_weights(
    payload: bytes,
    expected_shapes: Mapping[str, tuple[int, ...]] | None = None,
    *,
    check: Check | None = None,
    max_bytes: int = MAX_BYTES,
) -> Weights:
    """The validated weights in `payload`; names and shapes checked if `expected_shapes`."""
    msg = _message(payload, Kind.WEIGHTS, check, max_bytes)
    version = msg.meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 0:
        raise _fail("bad_version", f"version must be an integer >= 0, got {version!r}")
    motion_lambda = msg.meta.get("motion_lambda")
    if (
        isinstance(motion_lambda, bool)
        or not isinstance(motion_lambda, (int, float))
        or not 0.0 <= motion_lambda <= 1.0
    ):
        raise _fail("bad_meta", f"motion_lambda must be in [0, 1], got {motion_lambda!r}")
    weights = Weights(
        version=version,
        motion_lambda=float(motion_lambda),
        warm_start_done=_bool(msg.meta, "warm_start_done"),
        arrays=msg.arrays,
        epoch=_int(msg.meta, "epoch", high=MAX_EPOCH),
        counter=_int(msg.meta, "counter", high=MAX_COUNTER),
    )
    validate_weights(weights, expected_shapes)
    return weights


def validate_weights(
    weights: Weights, expected_shapes: Mapping[str, tuple[int, ...]] | None = None
) -> None:
    """None, or MessageError naming the first problem of `weights`."""
    if expected_shapes is not None:
        missing = [n for n in expected_shapes if n not in weights.arrays]
        if missing:
            raise _fail("missing_array", ", ".join(missing))
        extra = [n for n in weights.arrays if n not in expected_shapes]
        if extra:
            raise _fail("unexpected_array", ", ".join(extra))
    for name, array in weights.arrays.items():
        if array.dtype != np.float32:
            raise _fail("bad_dtype", f"{name} must be float32, got {array.dtype}")
        if expected_shapes is not None and tuple(array.shape) != tuple(expected_shapes[name]):
            raise _fail("bad_shape", f"{name} is {array.shape}, expected {expected_shapes[name]}")
        if not np.isfinite(array).all():
            raise _fail("non_finite", name)


# ---- control --------------------------------------------------------------------------------


def encode_control(control: Control, seal: Seal | None = None) -> bytes:
    meta: dict[str, Any] = {
        "pause": bool(control.pause),
        "learner_updates": control.learner_updates,
        "learner_inserts": control.learner_inserts,
        "run_finished": bool(control.run_finished),
        "epoch": control.epoch,
        "counter": control.counter,
    }
    if control.credits is not None:
        meta["credits"] = [[c[0], c[1], c[2]] for c in control.credits]
    return encode(Kind.CONTROL, meta, {}, seal=seal)


def decode_control(payload: bytes, *, check: Check | None = None) -> Control:
    msg = _message(payload, Kind.CONTROL, check, MAX_BYTES)
    if msg.arrays:
        raise _fail("unexpected_array", ", ".join(msg.arrays))
    return Control(
        pause=_bool(msg.meta, "pause"),
        learner_updates=_int(msg.meta, "learner_updates"),
        learner_inserts=_int(msg.meta, "learner_inserts"),
        run_finished=_bool(msg.meta, "run_finished"),
        epoch=_int(msg.meta, "epoch", high=MAX_EPOCH),
        counter=_int(msg.meta, "counter", high=MAX_COUNTER),
        credits=_credits(msg.meta),
    )


def _credits(meta: Mapping[str, Any]) -> tuple[Credit, ...] | None:
    """`Control.credits` from its wire form (absent: None), every entry checked."""
    if "credits" not in meta:
        return None
    value = meta["credits"]
    if not isinstance(value, list) or len(value) > MAX_CREDITS:
        raise _fail("bad_meta", f"credits must be a list of at most {MAX_CREDITS} entries")
    # One pass of plain type and range tests: a fleet host decodes every control once per actor
    # session, and the checked loop below took a fifth of a 64-actor bench process's CPU at 256
    # actors. Anything it does not accept goes through that loop, which names the problem.
    if all(
        type(e) is list
        and len(e) == 3
        and type(e[0]) is int
        and type(e[1]) is int
        and type(e[2]) is int
        and 0 <= e[0] <= MAX_INCARNATION
        and 0 <= e[1] <= MAX_INCARNATION
        and 0 <= e[2] <= MAX_SEQ
        for e in value
    ):
        return tuple(map(Credit._make, value))
    out = []
    for entry in value:
        if not isinstance(entry, list) or len(entry) != 3:
            raise _fail("bad_meta", "a credit must be [actor_id, incarnation, granted_seq]")
        row = dict(zip(("actor_id", "incarnation", "granted_seq"), entry, strict=True))
        out.append(
            Credit(
                _int(row, "actor_id", high=MAX_INCARNATION),
                _int(row, "incarnation", high=MAX_INCARNATION),
                _int(row, "granted_seq", high=MAX_SEQ),
            )
        )
    return tuple(out)


# ---- sequence tracking -------------------------------------------------------------------------


class SeqVerdict(NamedTuple):
    """What `SequenceTracker.observe` decided about one chunk."""

    accepted: bool
    reason: str
    """ok | new_incarnation | joined_late | resumed | gap (accepted); replayed_seq |
    inconsistent_index | retired_stream | too_many_streams (refused)."""
    lost: int
    """Transitions known lost just before this chunk (gap only)."""


Stream = tuple[int, int]
"""(actor_id, incarnation)."""


class SequenceTracker:
    """Per stream: the next expected seq and transition index; counts loss.

    A first chunk of an unseen incarnation with seq > 0 (the learner joined late) is accepted as
    `joined_late` without counting loss. Loss after the last received chunk of an incarnation
    cannot be seen here (`SentLedger` counts it once the actor has left). Rejected chunks leave
    the state unchanged, so the transitions of a rejected chunk are counted as lost once a later
    chunk arrives.

    Streams are kept apart by sender (the key that sealed them, "" unsealed), so one actor
    host's chunks never move another's stream, and each sender follows at most `max_streams`
    streams. Past that, its least recently seen stream is retired, not forgotten: a later chunk
    of it is refused (`retired_stream`), never taken again as `joined_late`. A sender whose
    `max_retired` retired streams are full too gets no new stream (`too_many_streams`): refusing
    is safe, forgetting would take replays.

    `state()` goes into the learner's checkpoint and `load_state()` restores it, so a resumed
    learner refuses every chunk it had taken before its checkpoint. The first chunk of a
    restored stream is accepted without counting the gap before it (`resumed`): chunks taken
    by the incarnation that died after its checkpoint were never lost in transit.
    """

    def __init__(self, max_streams: int = 4096, max_retired: int = 262_144) -> None:
        self._next: dict[str, OrderedDict[Stream, tuple[int, int]]] = {}
        self._retired: dict[str, set[Stream]] = {}
        self._resumed: dict[str, set[Stream]] = {}
        self._newest: OrderedDict[int, tuple[str, int]] = OrderedDict()
        """actor_id -> (sender, incarnation) of the stream of that id seen last."""
        self._max_streams = max_streams
        self._max_retired = max_retired
        self.lost_transitions = 0
        self.lost_chunks = 0
        self.rejected = 0

    def observe(
        self,
        actor_id: int,
        incarnation: int,
        seq: int,
        first_transition_index: int,
        n_transitions: int,
        sender: str = "",
    ) -> SeqVerdict:
        """The verdict on one chunk; updates the expected seq and index when accepted."""
        stream = (actor_id, incarnation)
        expected = self.expected(actor_id, incarnation, sender)
        if expected is None:
            retired = self._retired.get(sender, ())
            if stream in retired:
                return self._refuse("retired_stream")
            full = len(self._next.get(sender, ())) >= self._max_streams
            if full and len(retired) >= self._max_retired:
                return self._refuse("too_many_streams")
            fresh = seq == 0 and first_transition_index == 0
            reason = "new_incarnation" if fresh else "joined_late"
            self._advance(sender, stream, seq, first_transition_index, n_transitions)
            return SeqVerdict(True, reason, 0)
        expected_seq, expected_index = expected
        if seq < expected_seq:
            return self._refuse("replayed_seq")
        lost = first_transition_index - expected_index
        missing_chunks = seq - expected_seq
        # Each missing chunk held at least one transition; anything else is a sender bug.
        if lost < missing_chunks or (missing_chunks == 0 and lost != 0):
            return self._refuse("inconsistent_index")
        self._advance(sender, stream, seq, first_transition_index, n_transitions)
        resumed = self._resumed.get(sender)
        if resumed is not None and stream in resumed:
            resumed.discard(stream)
            return SeqVerdict(True, "resumed", 0)
        if missing_chunks == 0:
            return SeqVerdict(True, "ok", 0)
        self.lost_chunks += missing_chunks
        self.lost_transitions += lost
        return SeqVerdict(True, "gap", lost)

    def expected(self, actor_id: int, incarnation: int, sender: str = "") -> tuple[int, int] | None:
        """(next seq, next transition index) of a stream, or None if never seen (or retired)."""
        streams = self._next.get(sender)
        return None if streams is None else streams.get((actor_id, incarnation))

    def newest(self, actor_id: int) -> tuple[int, int] | None:
        """(incarnation, next seq) of the stream of `actor_id` seen last, or None: what the
        learner's ingest credits (`Control.credits`) are granted from."""
        found = self._newest.get(actor_id)
        if found is None:
            return None
        sender, incarnation = found
        expected = self.expected(actor_id, incarnation, sender)
        return None if expected is None else (incarnation, expected[0])

    def state(self) -> dict[str, list[list[Any]]]:
        """The dedup state as JSON-able rows, for a checkpoint: `streams` [sender, actor_id,
        incarnation, next seq, next index] oldest first, `retired` [sender, actor_id,
        incarnation]."""
        return {
            "streams": [
                [sender, actor_id, incarnation, seq, index]
                for sender, streams in self._next.items()
                for (actor_id, incarnation), (seq, index) in streams.items()
            ],
            "retired": [
                [sender, actor_id, incarnation]
                for sender, retired in self._retired.items()
                for actor_id, incarnation in sorted(retired)
            ],
        }

    def load_state(self, state: Any) -> int:
        """Follow the streams of a `state()` again; returns the rows taken (malformed ones,
        e.g. of a damaged checkpoint, are skipped)."""
        if not isinstance(state, Mapping):
            return 0
        taken = 0
        for row in state.get("retired") or ():
            if _row(row, 3):
                sender, actor_id, incarnation = row
                self._retired.setdefault(sender, set()).add((actor_id, incarnation))
                taken += 1
        for row in state.get("streams") or ():
            if _row(row, 5) and row[3] >= 1:
                sender, actor_id, incarnation, seq, index = row
                self._advance(sender, (actor_id, incarnation), seq - 1, index, 0)
                self._resumed.setdefault(sender, set()).add((actor_id, incarnation))
                taken += 1
        return taken

    def _refuse(self, reason: str) -> SeqVerdict:
        self.rejected += 1
        return SeqVerdict(False, reason, 0)

    def _advance(self, sender: str, stream: Stream, seq: int, first: int, n: int) -> None:
        streams = self._next.setdefault(sender, OrderedDict())
        streams[stream] = (seq + 1, first + n)
        streams.move_to_end(stream)
        self._newest[stream[0]] = (sender, stream[1])
        self._newest.move_to_end(stream[0])
        while len(self._newest) > self._max_streams * 4:
            self._newest.popitem(last=False)
        while len(streams) > self._max_streams:
            old, _ = streams.popitem(last=False)
            self._retired.setdefault(sender, set()).add(old)
            self._resumed.get(sender, set()).discard(old)


def _row(row: Any, n: int) -> bool:
    return (
        isinstance(row, (list, tuple))
        and len(row) == n
        and isinstance(row[0], str)
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in row[1:])
    )
