"""Wire format of every message: a versioned binary header, JSON metadata, raw array buffers.

Frame layout (all integers little-endian):

    offset  size  field
    0       4     magic b"DCLP"
    4       1     schema version (SCHEMA_VERSION)
    5       1     message kind (0-255, assigned by `messages.Kind`)
    6       2     flags (bit 0: an HMAC-SHA256 tag follows the data)
    8       4     length of the JSON metadata [bytes]
    12      4     reserved, 0
    16      8     length of the data section [bytes]
    24      ...   JSON (UTF-8): {"meta": {...}, "arrays": [{"name", "dtype", "shape", "offset"}]}
    ...           zero padding to a multiple of 8
    ...           data section: each array C-ordered little-endian at its 8-aligned `offset`
    ...           optional 32-byte tag: HMAC-SHA256(secret, every byte before it)

Arrays are laid out canonically (in order, each at the next 8-byte boundary), so decode checks
offsets exactly instead of trusting them. Nothing is unpickled; dtypes come from an allow-list.
Decode raises `CodecError(reason)` for anything malformed; `reason` is one short word.

Example:
    >>> frame = encode(1, {"seq": 0}, {"x": np.zeros((2, 3), np.float32)})
    >>> msg = decode(frame)
    >>> msg.kind, msg.meta, msg.arrays["x"].shape
    (1, {'seq': 0}, (2, 3))
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MAGIC = b"DCLP"
SCHEMA_VERSION = 2
"""2: weights carry the learner's `epoch`, transition chunks their `policy_epoch` (lineage)."""
HEADER = struct.Struct("<4sBBHIIQ")
HEADER_BYTES = HEADER.size  # 24
TAG_BYTES = 32
FLAG_TAG = 0x0001
KNOWN_FLAGS = FLAG_TAG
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
    "unknown_schema",
    "bad_flags",
    "bad_length",
    "missing_tag",
    "unexpected_tag",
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


def _pad(n: int) -> int:
    return -n % ALIGN


def _key(secret: bytes | str) -> bytes:
    key = secret.encode() if isinstance(secret, str) else bytes(secret)
    if not key:
        raise ValueError("an HMAC secret must not be empty")
    return key


def _reject_constant(name: str) -> Any:
    raise CodecError("bad_json", f"non-finite number {name} in metadata")


def encode(
    kind: int,
    meta: Mapping[str, Any],
    arrays: Mapping[str, np.ndarray] | None = None,
    secret: bytes | str | None = None,
) -> bytes:
    """One frame of `kind` with JSON `meta` and `arrays`; tagged with HMAC-SHA256 if `secret`."""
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
    flags = FLAG_TAG if secret is not None else 0
    parts: list[Any] = [
        HEADER.pack(MAGIC, SCHEMA_VERSION, kind, flags, len(meta_bytes), 0, data_len),
        meta_bytes,
        bytes(_pad(HEADER_BYTES + len(meta_bytes))),
    ]
    position = 0
    for array_offset, array in buffers:
        parts.append(bytes(array_offset - position))
        # A C-contiguous array exports its buffer: join copies it once, no tobytes() copy.
        parts.append(memoryview(array.reshape(-1)).cast("B") if array.size else b"")
        position = array_offset + array.nbytes
    frame = b"".join(parts)
    if secret is not None:
        frame += hmac.new(_key(secret), frame, hashlib.sha256).digest()
    return frame


def decode(
    payload: bytes | bytearray | memoryview,
    secret: bytes | str | None = None,
    max_bytes: int = MAX_BYTES,
    writable: bool = False,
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
    magic, version, kind, flags, meta_len, reserved, data_len = HEADER.unpack_from(view, 0)
    if magic != MAGIC:
        raise CodecError("bad_magic", repr(magic))
    if version != SCHEMA_VERSION:
        raise CodecError("unknown_schema", f"schema {version}, this build reads {SCHEMA_VERSION}")
    if flags & ~KNOWN_FLAGS or reserved:
        raise CodecError("bad_flags", f"flags {flags:#x}, reserved {reserved}")
    if meta_len > MAX_META_BYTES:
        raise CodecError("oversized", f"metadata of {meta_len} bytes")
    has_tag = bool(flags & FLAG_TAG)
    data_start = HEADER_BYTES + meta_len + _pad(HEADER_BYTES + meta_len)
    expected = data_start + data_len + (TAG_BYTES if has_tag else 0)
    if total < expected:
        raise CodecError("truncated", f"{total} bytes < {expected} declared")
    if total > expected:
        raise CodecError("bad_length", f"{total} bytes > {expected} declared")
    if secret is not None:
        if not has_tag:
            raise CodecError("missing_tag")
        body = total - TAG_BYTES
        tag = hmac.new(_key(secret), view[:body], hashlib.sha256).digest()
        if not hmac.compare_digest(tag, view[body:]):
            raise CodecError("bad_tag")
    elif has_tag:
        # A sender with a secret talking to a receiver without one is a misconfiguration.
        raise CodecError("unexpected_tag", "frame is authenticated but no secret was given")
    meta, descriptors = _read_json(view[HEADER_BYTES : HEADER_BYTES + meta_len])
    arrays = _read_arrays(view, data_start, data_len, descriptors, writable)
    return Message(kind=kind, meta=meta, arrays=arrays)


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
