import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from dclpp_dist.transport import codec
from dclpp_dist.transport.auth import (
    Ed25519Signer,
    Ed25519Verifier,
    HmacKey,
    generate_private_key,
    public_of,
)
from dclpp_dist.transport.codec import HEADER, HEADER_BYTES, Check, CodecError, Seal, decode, encode

RUN, KEY = "r1", "dclpp/r1/control"


def seal(secret, run=RUN, key=KEY):
    return None if secret is None else Seal(HmacKey(secret), run, key)


def check(secret, run=RUN, key=KEY):
    return None if secret is None else Check(HmacKey(secret), run, key)


DTYPES = ["float32", "float64", "int64", "int32", "uint8", "bool"]

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**63), 2**63)
    | st.text(max_size=8)
    | st.floats(allow_nan=False, allow_infinity=False),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=10,
)
metas = st.dictionaries(st.text(max_size=8), json_values, max_size=5)


@st.composite
def array_dicts(draw):
    names = draw(st.lists(st.text(min_size=1, max_size=10), max_size=5, unique=True))
    out = {}
    for name in names:
        dtype = draw(st.sampled_from(DTYPES))
        shape = draw(hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
        out[name] = draw(hnp.arrays(np.dtype(dtype), shape))
    return out


@settings(max_examples=150, deadline=None)
@given(
    kind=st.integers(0, 255),
    meta=metas,
    arrays=array_dicts(),
    secret=st.none() | st.binary(min_size=1, max_size=16),
)
def test_round_trip(kind, meta, arrays, secret):
    frame = encode(kind, meta, arrays, seal=seal(secret))
    msg = decode(frame, check=check(secret))
    assert msg.kind == kind
    assert msg.sender == ("" if secret is None else "run")
    assert msg.meta == json.loads(json.dumps(meta))
    assert list(msg.arrays) == list(arrays)
    for name, a in arrays.items():
        b = msg.arrays[name]
        assert b.dtype == a.dtype and b.shape == a.shape
        np.testing.assert_array_equal(b, a)


def test_decode_is_a_view_unless_writable():
    frame = encode(1, {}, {"x": np.arange(6, dtype=np.float32).reshape(2, 3)})
    view = decode(frame).arrays["x"]
    assert not view.flags.writeable and view.base is not None
    copy = decode(frame, writable=True).arrays["x"]
    copy[0, 0] = 5.0
    assert view[0, 0] == 0.0
    np.testing.assert_array_equal(decode(memoryview(frame)).arrays["x"], view)


def test_arrays_are_aligned_and_little_endian():
    frame = encode(1, {"a": 1}, {"b": np.ones(3, np.bool_), "x": np.arange(3, dtype=">i8")})
    msg = decode(frame)
    assert msg.arrays["x"].dtype.str == "<i8" and msg.arrays["x"].tolist() == [0, 1, 2]
    doc = json.loads(frame[HEADER_BYTES : HEADER_BYTES + HEADER.unpack_from(frame)[4]])
    assert [d["offset"] % 8 for d in doc["arrays"]] == [0, 0]


def _frame(
    meta_doc=None,
    data=b"",
    version=codec.SCHEMA_VERSION,
    kind=1,
    flags=0,
    reserved=0,
    magic=codec.MAGIC,
    meta_raw=None,
    data_len=None,
):
    """A hand-built frame (no tag) for the malformed cases."""
    raw = (
        meta_raw
        if meta_raw is not None
        else json.dumps(meta_doc if meta_doc is not None else {"meta": {}, "arrays": []}).encode()
    )
    pad = -(HEADER_BYTES + len(raw)) % 8
    header = HEADER.pack(
        magic, version, kind, flags, len(raw), reserved, len(data) if data_len is None else data_len
    )
    return header + raw + bytes(pad) + data


def _one(dtype="float32", shape=(2,), offset=0):
    return {"meta": {}, "arrays": [{"name": "x", "dtype": dtype, "shape": shape, "offset": offset}]}


def test_hand_built_frame_decodes():
    msg = decode(_frame(_one(), np.array([1.0, 2.0], "<f4").tobytes()))
    assert msg.arrays["x"].tolist() == [1.0, 2.0]


good = encode(3, {"k": 1}, {"x": np.zeros(2, np.float32)})
tagged = encode(3, {"k": 1}, {"x": np.zeros(2, np.float32)}, seal=seal(b"s3cret"))
S3 = {"check": check(b"s3cret")}


@pytest.mark.parametrize(
    "reason,payload,kwargs",
    [
        ("not_bytes", "a string", {}),
        ("oversized", good, {"max_bytes": len(good) - 1}),
        ("truncated", good[:10], {}),
        ("truncated", good[:-1], {}),
        ("truncated", b"", {}),
        ("bad_magic", b"XXXX" + good[4:], {}),
        ("old_schema", _frame(version=1), {}),  # schema 1 had no weights lineage
        ("old_schema", _frame(version=2), {}),  # schema 2: a bare HMAC of the bytes
        ("unknown_schema", _frame(version=4), {}),
        ("unknown_schema", _frame(version=255), {}),
        ("bad_flags", _frame(flags=0x8000), {}),
        ("bad_flags", _frame(reserved=1), {}),
        ("bad_length", good + b"\0", {}),
        ("oversized", _frame(meta_raw=b" " * (codec.MAX_META_BYTES + 1)), {}),
        ("missing_tag", good, S3),
        ("unexpected_tag", tagged, {}),
        ("bad_tag", tagged, {"check": check(b"wrong")}),
        ("bad_tag", tagged[:40] + bytes([tagged[40] ^ 1]) + tagged[41:], S3),
        ("bad_tag", tagged[:-1] + bytes([tagged[-1] ^ 1]), S3),
        ("bad_tag", tagged, {"check": check(b"s3cret", run="r2")}),  # another run's
        ("bad_tag", tagged, {"check": check(b"s3cret", key="dclpp/r1/weights")}),  # another key's
        ("bad_seal", tagged[:-36] + bytes([9]) + tagged[-35:], S3),  # sender length 9, not 3
        ("bad_seal", tagged[:-37] + bytes([7]) + tagged[-36:], S3),  # no seal scheme 7
        ("bad_seal", tagged[:-35] + b"r n" + tagged[-32:], S3),  # a sender name with a space
        ("bad_flags", _frame(reserved=1), S3),  # a seal length without the seal flag
        ("bad_json", _frame(meta_raw=b"{not json"), {}),
        ("bad_json", _frame(meta_raw=b"\xff\xfe"), {}),
        ("bad_json", _frame(meta_raw=b'{"meta": {"x": NaN}, "arrays": []}'), {}),
        ("bad_json", _frame(meta_raw=b"[" * 100_000), {}),
        ("bad_meta", _frame([]), {}),
        ("bad_meta", _frame({"meta": {}}), {}),
        ("bad_meta", _frame({"meta": [], "arrays": []}), {}),
        ("bad_meta", _frame({"meta": {}, "arrays": [{"name": "x"}]}), {}),
        (
            "bad_name",
            _frame(
                {
                    "meta": {},
                    "arrays": [
                        {"name": "x", "dtype": "uint8", "shape": [0], "offset": 0},
                        {"name": "x", "dtype": "uint8", "shape": [0], "offset": 0},
                    ],
                }
            ),
            {},
        ),
        (
            "bad_name",
            _frame(
                {"meta": {}, "arrays": [{"name": 5, "dtype": "uint8", "shape": [0], "offset": 0}]}
            ),
            {},
        ),
        ("bad_dtype", _frame(_one(dtype="object"), bytes(8)), {}),
        ("bad_dtype", _frame(_one(dtype="<f4"), bytes(8)), {}),
        ("bad_dtype", _frame(_one(dtype=None), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=[-1]), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=[2.0]), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=[True]), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=2), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=[1] * 9), bytes(8)), {}),
        ("bad_shape", _frame(_one(shape=[0, 2**62]), bytes(0)), {}),
        ("bad_layout", _frame(_one(shape=[3]), bytes(8)), {}),
        ("bad_layout", _frame(_one(shape=[1]), bytes(8)), {}),
        ("bad_layout", _frame(_one(offset=4), bytes(12)), {}),
        ("bad_layout", _frame(_one(shape=[2**40]), bytes(8)), {}),
        ("truncated", _frame(_one(), bytes(8), data_len=2**40), {"max_bytes": 2**41}),
        ("bad_value", _frame(_one(dtype="bool", shape=[2]), b"\x01\x02"), {}),
    ],
)
def test_every_reason(reason, payload, kwargs):
    with pytest.raises(CodecError) as err:
        decode(payload, **kwargs)
    assert err.value.reason == reason
    assert err.value.reason in codec.REASONS


def test_encode_refuses_what_it_cannot_send():
    for reason, args in [
        ("bad_dtype", (1, {}, {"x": np.zeros(2, np.float16)})),
        ("bad_dtype", (1, {}, {"x": np.array(["a"])})),
        ("bad_name", (1, {}, {"": np.zeros(2)})),
        ("bad_meta", (1, {"x": float("nan")}, {})),
        ("bad_meta", (1, {"x": object()}, {})),
        ("bad_meta", (256, {}, {})),
        ("bad_meta", (1, [], {})),
    ]:
        with pytest.raises(CodecError) as err:
            encode(*args)
        assert err.value.reason == reason


def test_hmac_accepts_the_right_secret_only():
    frame = encode(2, {"v": 1}, {"w": np.ones(4, np.float32)}, seal=seal("k1"))
    # The seal: scheme, sender length, sender "run", 32-byte tag.
    assert len(frame) == len(encode(2, {"v": 1}, {"w": np.ones(4, np.float32)})) + 2 + 3 + 32
    assert decode(frame, check=check("k1")).meta == {"v": 1}
    assert decode(frame, check=check(b"k1")).meta == {"v": 1}
    for secret in ("k2", b"k1x", "K1"):
        with pytest.raises(CodecError, match="bad_tag"):
            decode(frame, check=check(secret))
    # Stripping the seal and clearing the flag does not get past a receiver with a secret.
    stripped = bytearray(frame[: -(2 + 3 + 32)])
    struct.pack_into("<HII", stripped, 6, 0, HEADER.unpack_from(frame)[4], 0)
    with pytest.raises(CodecError, match="missing_tag"):
        decode(bytes(stripped), check=check("k1"))
    with pytest.raises(ValueError):
        HmacKey(b"")


def test_ed25519_seals_verify_with_the_senders_public_key_only():
    a, b = generate_private_key(), generate_private_key()
    frame = encode(
        2, {"v": 1}, {"w": np.ones(4, np.float32)}, seal=Seal(Ed25519Signer(a), RUN, KEY)
    )
    got = decode(frame, check=Check(Ed25519Verifier([public_of(b), public_of(a)]), RUN, KEY))
    assert got.sender == Ed25519Signer(a).sender and got.meta == {"v": 1}
    for verifier, reason in (
        (Ed25519Verifier([public_of(b)]), "unknown_sender"),
        (HmacKey(b"k" * 32), "unknown_sender"),
    ):
        with pytest.raises(CodecError) as err:
            decode(frame, check=Check(verifier, RUN, KEY))
        assert err.value.reason == reason

    # b signs, but names a's fingerprint as the sender: a's key does not verify it.
    class Impostor:
        scheme, sender = codec.SCHEME_ED25519, Ed25519Signer(a).sender
        sign = Ed25519Signer(b).sign

    forged = encode(2, {"v": 1}, {}, seal=Seal(Impostor(), RUN, KEY))
    with pytest.raises(CodecError) as err:
        decode(forged, check=Check(Ed25519Verifier([public_of(a)]), RUN, KEY))
    assert err.value.reason == "bad_tag"


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_raise_only_codec_errors(data):
    for payload in (data, codec.MAGIC + data, good[:HEADER_BYTES] + data):
        try:
            decode(payload)
        except CodecError:
            pass


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_mutated_frames_raise_only_codec_errors(data):
    frame = bytearray(data.draw(st.sampled_from([good, tagged])))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(frame) - 1))
        frame[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(frame)))
    for payload in (bytes(frame), bytes(frame[:cut])):
        for secret in (None, b"s3cret"):
            try:
                decode(payload, check=check(secret))
            except CodecError:
                pass
