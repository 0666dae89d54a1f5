"""Wire format of every message: a versioned binary header, JSON metadata, raw array buffers.

Frame layout (all integers little-endian):

    offset  size  field
    0       4     magic b"DCLP"
    4       1     schema version (SCHEMA_VERSION)
    5       1     message kind (0-255, assigned by `messages.Kind`)
    6       2     flags (bit 0: a seal follows the data)
    8       4     length of the JSON metadata [bytes]
    12      4     length of the seal [bytes], 0 without one
    16      8     length of the data section [bytes]
    24      ...   JSON (UTF-8): {"meta": {...}, "arrays": [{"name", "dtype", "shape", "offset"}]}
    ...           zero padding to a multiple of 8
    ...           data section: each array C-ordered little-endian at its 8-aligned `offset`
    ...           optional seal: scheme (1 byte: 1 HMAC-SHA256, 2 Ed25519), sender length n
                  (1 byte), sender (n ASCII bytes), tag (32 or 64 bytes)

The tag authenticates more than the bytes: it is made over

    DOMAIN | u16 len | run id | u16 len | key expression | SHA-256(every byte before the tag)

so a frame is valid only on the key and in the run it was made for (a frame of another run or
another actor's key is refused even with the same secret). Freshness (epochs, counters) is in
the metadata the tag covers; `messages` checks it. The signers and verifiers live in `auth`.

Arrays are laid out canonically (in order, each at the next 8-byte boundary), so decode checks
offsets exactly instead of trusting them. Nothing is unpickled; dtypes come from an allow-list.
Decode raises `CodecError(reason)` for anything malformed; `reason` is one short word.

Example:
    >>> frame = encode(1, {"seq": 0}, {"x": np.zeros((2, 3), np.float32)})
    >>> msg = decode(frame)
    >>> msg.kind, msg.meta, msg.arrays["x"].shape
    (1, {'seq': 0}, (2, 3))
    >>> sealed = encode(1, {}, {}, seal=Seal(HmacKey(b"k" * 32), "run1", "dclpp/run1/control"))
    >>> decode(sealed, check=Check(HmacKey(b"k" * 32), "run1", "dclpp/run1/control")).sender
    'run'
"""

from __future__ import annotations

import hashlib
import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

MAGIC = b"DCLP"
SCHEMA_VERSION = 3
"""2: weights carry the learner's `epoch`, transition chunks their `policy_epoch` (lineage).
3: the seal (sender, scheme, tag over run id, key and frame) replaces the bare HMAC of the bytes;
weights and control carry the learner's epoch and counter, chunks the learner epoch they go to.
Unsealed frames are laid out as in 2, so an interface that is never sealed (the robot's drive
messages) keeps speaking 2 (`encode(version=2)`, `decode(version=2)`)."""
FIRST_SEALED_SCHEMA = 3
HEADER = struct.Struct("<4sBBHIIQ")
HEADER_BYTES = HEADER.size  # 24
FLAG_SEAL = 0x0001
KNOWN_FLAGS = FLAG_SEAL
SCHEME_HMAC_SHA256 = 1
SCHEME_ED25519 = 2
TAG_BYTES = {SCHEME_HMAC_SHA256: 32, SCHEME_ED25519: 64}
"""Tag length of each seal scheme [bytes]."""
MAX_SENDER_CHARS = 64
DOMAIN = b"dclpp-seal-3\0"
"""Prefix of every authenticated message: a tag made for another purpose never verifies here."""
ALIGN = 8
MAX_BYTES = 64 * 2**20
"""Default largest frame decode accepts [bytes]; weights of the paper's networks are ~1-2 MB."""
MAX_META_BYTES = 1 * 2**20
"""Largest JSON metadata accepted [bytes]."""
MAX_ARRAYS = 1024
MAX_NDIM = 8
MAX_DIM = 2**40
MAX_NAME_CHARS = 256
DTYPES = {
    name: np.dtype(name).newbyteorder("<")
    for name in ("float32", "float64", "int64", "int32", "uint8", "bool")
}
"""The allow-list of array dtypes on the wire, little-endian."""

REASONS = (
    "not_bytes",
    "oversized",
    "truncated",
    "bad_magic",
    "old_schema",
    "unknown_schema",
    "bad_flags",
    "bad_length",
    "missing_tag",
    "unexpected_tag",
    "bad_seal",
    "unknown_sender",
    "bad_tag",
    "bad_json",
    "bad_meta",
    "bad_name",
    "bad_dtype",
    "bad_shape",
    "bad_layout",
    "bad_value",
)
"""Every `CodecError.reason` this module raises."""


class CodecError(ValueError):
    """A frame that cannot be encoded or decoded; `reason` is machine-readable (see REASONS)."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class Message:
    """A decoded frame: kind code, JSON metadata and named arrays (read-only unless copied)."""

    kind: int
    meta: dict[str, Any]
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    sender: str = ""
    """Who sealed it, verified (`auth`: "run" for the run secret, else a key fingerprint); "" if
    the frame was not sealed."""


class Signer(Protocol):
    """Makes the tag of a seal (`auth.HmacKey`, `auth.Ed25519Signer`)."""

    scheme: int
    sender: str

    def sign(self, message: bytes) -> bytes: ...


class Verifier(Protocol):
    """Checks the tag of a seal; returns "" when valid, else a reason of REASONS."""

    def verify(self, scheme: int, sender: str, message: bytes, tag: bytes) -> str: ...


@dataclass(frozen=True)
class Seal:
    """How a frame is sealed: by `signer`, for `key` of run `run_id`."""

    signer: Signer
    run_id: str
    key: str


@dataclass(frozen=True)
class Check:
    """What a received frame must be: sealed by someone `verifier` accepts, for `key` of
    `run_id` (the key it arrived on)."""

    verifier: Verifier
    run_id: str
    key: str


def sealed_message(run_id: str, key: str, digest: bytes, domain: bytes = DOMAIN) -> bytes:
    """The bytes a tag is made over: `domain`, run id and key (length-prefixed), body digest."""
    run, where = run_id.encode("utf-8"), key.encode("utf-8")
    if len(run) > 0xFFFF or len(where) > 0xFFFF:
        raise CodecError("bad_seal", "run id or key longer than 65535 bytes")
    return b"".join(
        (domain, struct.pack("<H", len(run)), run, struct.pack("<H", len(where)), where, digest)
    )


def _valid_sender(sender: Any) -> bool:
    return (
        isinstance(sender, str)
        and 0 < len(sender) <= MAX_SENDER_CHARS
        and sender.isascii()
        and all(ch.isalnum() or ch in "-_" for ch in sender)
    )


def _pad(n: int) -> int:
    return -n % ALIGN


def _reject_constant(name: str) -> Any:
    raise CodecError("bad_json", f"non-finite number {name} in metadata")


def encode(
    kind: int,
    meta: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray] | None = None,
    seal: Seal | None = None,
    version: int = SCHEMA_VERSION,
) -> bytes:
    """One frame of `kind` with JSON `meta` and `arrays`; sealed for its key if `seal`."""
    if seal is not None and version < FIRST_SEALED_SCHEMA:
        raise CodecError("bad_seal", f"schema {version} frames are never sealed")
    if isinstance(kind, bool) or not isinstance(kind, int) or not 0 <= kind <= 255:
        raise CodecError("bad_meta", f"kind must be an integer in [0, 255], got {kind!r}")
    if not isinstance(meta, Mapping):
        raise CodecError("bad_meta", f"meta must be a mapping, got {type(meta).__name__}")
    arrays = dict(arrays or {})
    if len(arrays) > MAX_ARRAYS:
        raise CodecError("bad_layout", f"more than {MAX_ARRAYS} arrays")
    buffers, descriptors, offset = [], [], 0
    for name, value in arrays.items():
        if not isinstance(name, str) or not name or len(name) > MAX_NAME_CHARS:
            raise CodecError("bad_name", f"array names must be non-empty strings, got {name!r}")
        array = np.asarray(value)
        wire = DTYPES.get(array.dtype.name)
        if wire is None:
            raise CodecError("bad_dtype", f"{name}: dtype {array.dtype} is not allowed")
        if array.ndim > MAX_NDIM:
            raise CodecError("bad_shape", f"{name}: more than {MAX_NDIM} dimensions")
        array = np.asarray(array, dtype=wire, order="C")  # ascontiguousarray would make 0-d 1-d
        offset += _pad(offset)
        descriptors.append(
            {"name": name, "dtype": wire.name, "shape": list(array.shape), "offset": offset}
        )
        buffers.append((offset, array))
        offset += array.nbytes
    data_len = offset
    try:
        text = json.dumps(
            {"meta": dict(meta), "arrays": descriptors},
            allow_nan=False,
            separators=(",", ":"),
            ensure_ascii=False,
        )
    except (TypeError, ValueError) as exc:
        raise CodecError("bad_meta", str(exc)) from None
    meta_bytes = text.encode("utf-8")
    if len(meta_bytes) > MAX_META_BYTES:
        raise CodecError("oversized", f"metadata of {len(meta_bytes)} bytes")
    flags, seal_head = 0, b""
    if seal is not None:
        signer = seal.signer
        tag_len = TAG_BYTES.get(signer.scheme)
        if tag_len is None or not _valid_sender(signer.sender):
            raise CodecError("bad_seal", f"scheme {signer.scheme!r}, sender {signer.sender!r}")
        sender = signer.sender.encode("ascii")
        seal_head = bytes((signer.scheme, len(sender))) + sender
        flags = FLAG_SEAL
    seal_len = len(seal_head) + (TAG_BYTES[seal.signer.scheme] if seal is not None else 0)
    parts: list[Any] = [
        HEADER.pack(MAGIC, version, kind, flags, len(meta_bytes), seal_len, data_len),
        meta_bytes,
        bytes(_pad(HEADER_BYTES + len(meta_bytes))),
    ]
    position = 0
    for array_offset, array in buffers:
        parts.append(bytes(array_offset - position))
        # A C-contiguous array exports its buffer: join copies it once, no tobytes() copy.
        parts.append(memoryview(array.reshape(-1)).cast("B") if array.size else b"")
        position = array_offset + array.nbytes
    if seal is None:
        return b"".join(parts)
    parts.append(seal_head)
    frame = b"".join(parts)
    message = sealed_message(seal.run_id, seal.key, hashlib.sha256(frame).digest())
    tag = seal.signer.sign(message)
    if len(tag) != TAG_BYTES[seal.signer.scheme]:
        raise CodecError("bad_seal", f"the signer made a tag of {len(tag)} bytes")
    return frame + tag


def decode(
    payload: bytes | bytearray | memoryview,
    check: Check | None = None,
    max_bytes: int = MAX_BYTES,
    writable: bool = False,
    version: int = SCHEMA_VERSION,
) -> Message:
    """The Message in `payload`, or CodecError; arrays view `payload` unless `writable`."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise CodecError("not_bytes", f"payload is a {type(payload).__name__}")
    try:
        view = memoryview(payload).cast("B")
    except TypeError as exc:  # a non-contiguous memoryview
        raise CodecError("not_bytes", str(exc)) from None
    total = view.nbytes
    if total > max_bytes:
        raise CodecError("oversized", f"{total} bytes > {max_bytes}")
    if total < HEADER_BYTES:
        raise CodecError("truncated", f"{total} bytes < header of {HEADER_BYTES}")
    magic, got, kind, flags, meta_len, seal_len, data_len = HEADER.unpack_from(view, 0)
    if magic != MAGIC:
        raise CodecError("bad_magic", repr(magic))
    if got < version:
        # Every process of a run must run one build: say so, not just "unknown".
        raise CodecError(
            "old_schema", f"a frame of an older build (schema {got}; this one reads {version})"
        )
    if got != version:
        raise CodecError("unknown_schema", f"schema {got}, this build reads {version}")
    sealed = bool(flags & FLAG_SEAL)
    if flags & ~KNOWN_FLAGS or (seal_len and not sealed):
        raise CodecError("bad_flags", f"flags {flags:#x}, seal length {seal_len}")
    if meta_len > MAX_META_BYTES:
        raise CodecError("oversized", f"metadata of {meta_len} bytes")
    data_start = HEADER_BYTES + meta_len + _pad(HEADER_BYTES + meta_len)
    expected = data_start + data_len + seal_len
    if total < expected:
        raise CodecError("truncated", f"{total} bytes < {expected} declared")
    if total > expected:
        raise CodecError("bad_length", f"{total} bytes > {expected} declared")
    sender = ""
    if check is not None:
        if not sealed:
            raise CodecError("missing_tag")
        sender = _verify(view, total - seal_len, total, check)
    elif sealed:
        # A sender with credentials talking to a receiver without any is a misconfiguration.
        raise CodecError("unexpected_tag", "frame is sealed but this receiver checks no seal")
    meta, descriptors = _read_json(view[HEADER_BYTES : HEADER_BYTES + meta_len])
    arrays = _read_arrays(view, data_start, data_len, descriptors, writable)
    return Message(kind=kind, meta=meta, arrays=arrays, sender=sender)


def _verify(view: memoryview, seal_start: int, total: int, check: Check) -> str:
    """The verified sender of the seal in `view[seal_start:total]`, or CodecError."""
    if total - seal_start < 3:
        raise CodecError("bad_seal", f"a seal of {total - seal_start} bytes")
    scheme, n = view[seal_start], view[seal_start + 1]
    tag_len = TAG_BYTES.get(scheme)
    tag_start = seal_start + 2 + n
    if tag_len is None or tag_start + tag_len != total:
        raise CodecError("bad_seal", f"scheme {scheme}, sender of {n} bytes, {total} in all")
    try:
        sender = str(view[seal_start + 2 : tag_start], "ascii")
    except UnicodeDecodeError:
        raise CodecError("bad_seal", "sender is not ASCII") from None
    if not _valid_sender(sender):
        raise CodecError("bad_seal", f"sender {sender!r}")
    message = sealed_message(check.run_id, check.key, hashlib.sha256(view[:tag_start]).digest())
    reason = check.verifier.verify(scheme, sender, message, bytes(view[tag_start:total]))
    if reason:
        raise CodecError(reason, f"sender {sender}")
    return sender


def _read_json(raw: memoryview) -> tuple[dict[str, Any], list[Any]]:
    try:
        doc = json.loads(str(raw, "utf-8"), parse_constant=_reject_constant)
    except CodecError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CodecError("bad_json", str(exc)[:200]) from None
    if not isinstance(doc, dict) or set(doc) != {"meta", "arrays"}:
        raise CodecError("bad_meta", "metadata must be an object with 'meta' and 'arrays'")
    meta, descriptors = doc["meta"], doc["arrays"]
    if not isinstance(meta, dict) or not isinstance(descriptors, list):
        raise CodecError("bad_meta", "'meta' must be an object and 'arrays' a list")
    if len(descriptors) > MAX_ARRAYS:
        raise CodecError("bad_layout", f"more than {MAX_ARRAYS} arrays")
    return meta, descriptors


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _read_arrays(
    view: memoryview, data_start: int, data_len: int, descriptors: list[Any], writable: bool
) -> dict[str, np.ndarray]:
    arrays: dict[str, np.ndarray] = {}
    position = 0
    for d in descriptors:
        if not isinstance(d, dict) or set(d) != {"name", "dtype", "shape", "offset"}:
            raise CodecError("bad_meta", "descriptors need exactly name, dtype, shape, offset")
        name, dtype_name, shape, offset = d["name"], d["dtype"], d["shape"], d["offset"]
        if not isinstance(name, str) or not name or len(name) > MAX_NAME_CHARS or name in arrays:
            raise CodecError("bad_name", f"array name {name!r} is empty, too long or repeated")
        dtype = DTYPES.get(dtype_name) if isinstance(dtype_name, str) else None
        if dtype is None:
            raise CodecError("bad_dtype", f"{name}: dtype {dtype_name!r} is not allowed")
        if (
            not isinstance(shape, list)
            or len(shape) > MAX_NDIM
            or not all(_is_count(n) and n <= MAX_DIM for n in shape)
        ):
            raise CodecError("bad_shape", f"{name}: shape {shape!r}")
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        position += _pad(position)
        if not _is_count(offset) or offset != position:
            raise CodecError("bad_layout", f"{name}: offset {offset!r}, expected {position}")
        if position + nbytes > data_len:
            raise CodecError("bad_layout", f"{name}: {nbytes} bytes overrun the data section")
        array = np.frombuffer(view, dtype=dtype, count=count, offset=data_start + position)
        array = array.reshape(tuple(shape))
        if dtype.kind == "b" and count and array.view(np.uint8).max() > 1:
            raise CodecError("bad_value", f"{name}: bool bytes other than 0 and 1")
        if writable and not array.flags.writeable:
            array = array.copy()
        arrays[name] = array
        position += nbytes
    if position != data_len:
        raise CodecError("bad_layout", f"arrays cover {position} of {data_len} data bytes")
    return arrays
