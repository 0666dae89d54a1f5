"""Drive wire format: round trips, versioned header, and every malformed case a reason."""

import json
import struct

import numpy as np
import pytest

from dclpp_dist.transport import codec
from dclpp_dist.transport.codec import CodecError
from dclpp_dist.transport.drive_messages import (
    DRIVE_SCHEMA,
    Command,
    DriveKind,
    Goal,
    Odometry,
    Scan,
    decode_command,
    decode_drive_status,
    decode_goal,
    decode_odometry,
    decode_scan,
    encode_command,
    encode_drive_status,
    encode_goal,
    encode_odometry,
    encode_scan,
)
from dclpp_dist.transport.keys import DriveKeys, KeyFormatError


def _scan(n=540, **kw):
    rng = np.random.default_rng(0)
    fields = dict(
        seq=3, stamp_s=12.5, ranges_m=rng.uniform(0.1, 15, n), valid=rng.uniform(size=n) > 0.2
    )
    fields.update(kw)
    return Scan(**fields)


def test_scan_round_trip_keeps_float64_bits_and_optional_arrays():
    rng = np.random.default_rng(1)
    scan = _scan(
        radial_velocity_mps=rng.normal(size=540),
        relative_velocity_body_mps=rng.normal(size=(540, 2)),
    )
    got = decode_scan(encode_scan(scan))
    assert got.seq == 3 and got.stamp_s == 12.5
    assert np.array_equal(got.ranges_m, scan.ranges_m) and np.array_equal(got.valid, scan.valid)
    assert np.array_equal(got.radial_velocity_mps, scan.radial_velocity_mps)
    assert np.array_equal(got.relative_velocity_body_mps, scan.relative_velocity_body_mps)
    plain = decode_scan(encode_scan(_scan(ranges_m=np.ones(540, np.float32))))
    assert plain.radial_velocity_mps is None and plain.ranges_m.dtype == np.float64


def test_odometry_goal_command_status_round_trip():
    odom = Odometry(
        seq=7, stamp_s=1.0, x_m=0.1 + 0.2, y_m=-3.0, yaw_rad=3.14159, v_mps=0.5, omega_radps=-1.25
    )
    assert decode_odometry(encode_odometry(odom)) == odom  # floats are exact in JSON
    assert decode_goal(encode_goal(Goal(1.0, 2.0))) == Goal(1.0, 2.0)
    goal = Goal(1.0, 2.0, accel_v_max_mps2=2.5, accel_omega_max_radps2=1.5)
    assert decode_goal(encode_goal(goal)) == goal
    cmd = Command(
        seq=4,
        scan_seq=-1,
        stamp_s=9.0,
        v_mps=0.0,
        omega_radps=0.0,
        stop=True,
        reason="scan_timeout",
    )
    assert decode_command(encode_command(cmd)) == cmd
    assert decode_drive_status(encode_drive_status({"state": "driving"})) == {"state": "driving"}


def test_frames_carry_the_versioned_codec_header():
    frame = encode_odometry(Odometry(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    magic, version, kind = struct.unpack_from("<4sBB", frame)
    # Schema 2 although the training messages moved to 3: a robot's bridge is unchanged.
    assert magic == b"DCLP" and version == DRIVE_SCHEMA == 2 and kind == DriveKind.ODOMETRY
    doc = json.loads(frame[24 : 24 + struct.unpack_from("<I", frame, 8)[0]])
    assert doc["meta"]["seq"] == 0 and doc["arrays"] == []  # a bridge needs only json + struct
    future = bytearray(frame)
    future[4] = DRIVE_SCHEMA + 1
    with pytest.raises(CodecError) as e:
        decode_odometry(bytes(future))
    assert e.value.reason == "unknown_schema"


def _frame(kind, meta, arrays=None):
    return codec.encode(kind, meta, arrays or {}, version=DRIVE_SCHEMA)


MALFORMED_SCANS = {
    "garbage": (b"hello", "truncated"),
    "wrong_kind": (encode_goal(Goal(0.0, 0.0)), "wrong_kind"),
    "no_seq": (
        _frame(
            DriveKind.SCAN, {"stamp_s": 0.0}, {"ranges_m": np.ones(4), "valid": np.ones(4, bool)}
        ),
        "bad_meta",
    ),
    "negative_seq": (
        _frame(
            DriveKind.SCAN,
            {"seq": -1, "stamp_s": 0.0},
            {"ranges_m": np.ones(4), "valid": np.ones(4, bool)},
        ),
        "bad_meta",
    ),
    "no_valid": (
        _frame(DriveKind.SCAN, {"seq": 0, "stamp_s": 0.0}, {"ranges_m": np.ones(4)}),
        "missing_array",
    ),
    "int_ranges": (
        _frame(
            DriveKind.SCAN,
            {"seq": 0, "stamp_s": 0.0},
            {"ranges_m": np.ones(4, np.int64), "valid": np.ones(4, bool)},
        ),
        "bad_dtype",
    ),
    "shape_mismatch": (
        _frame(
            DriveKind.SCAN,
            {"seq": 0, "stamp_s": 0.0},
            {"ranges_m": np.ones(4), "valid": np.ones(5, bool)},
        ),
        "bad_shape",
    ),
    "nan_valid_range": (
        _frame(
            DriveKind.SCAN,
            {"seq": 0, "stamp_s": 0.0},
            {"ranges_m": np.array([1.0, np.nan]), "valid": np.ones(2, bool)},
        ),
        "non_finite",
    ),
    "bad_velocity_shape": (
        _frame(
            DriveKind.SCAN,
            {"seq": 0, "stamp_s": 0.0},
            {
                "ranges_m": np.ones(2),
                "valid": np.ones(2, bool),
                "relative_velocity_body_mps": np.ones(2),
            },
        ),
        "bad_shape",
    ),
    "extra_array": (
        _frame(
            DriveKind.SCAN,
            {"seq": 0, "stamp_s": 0.0},
            {"ranges_m": np.ones(2), "valid": np.ones(2, bool), "pickle": np.ones(1, np.uint8)},
        ),
        "unexpected_array",
    ),
}


@pytest.mark.parametrize("case", sorted(MALFORMED_SCANS))
def test_malformed_scan_raises_a_reason(case):
    frame, reason = MALFORMED_SCANS[case]
    with pytest.raises(CodecError) as e:
        decode_scan(frame)
    assert e.value.reason == reason


def test_a_nan_range_on_an_invalid_beam_is_allowed():
    scan = decode_scan(encode_scan(Scan(0, 0.0, np.array([1.0, np.nan]), np.array([True, False]))))
    assert scan.valid.tolist() == [True, False]


@pytest.mark.parametrize(
    "meta",
    [
        {"x_m": 1.0},
        {"x_m": "1", "y_m": 0.0},
        {"x_m": 1.0, "y_m": 0.0, "accel_v_max_mps2": 0.0},
        {"x_m": True, "y_m": 0.0},
    ],
)
def test_malformed_goal_is_bad_meta(meta):
    with pytest.raises(CodecError) as e:
        decode_goal(_frame(DriveKind.GOAL, meta))
    assert e.value.reason == "bad_meta"


def test_drive_keys():
    k = DriveKeys("lab/r2")
    assert (k.scan, k.odom, k.goal, k.cmd_vel, k.status) == (
        "lab/r2/scan",
        "lab/r2/odom",
        "lab/r2/goal",
        "lab/r2/cmd_vel",
        "lab/r2/status",
    )
    assert DriveKeys().inputs() == "dclpp/robot/*"
    for bad in ("", "a/*", "a//b", "a/**", "sp ace"):
        with pytest.raises(KeyFormatError):
            DriveKeys(bad)


# The robot-side bridge of docs/deploy.md, with nothing but struct, json and numpy.
def bridge_frame(kind, meta, arrays=()):
    """arrays: (name, numpy array) pairs, little-endian, C order."""
    descriptors, data = [], b""
    for name, a in arrays:
        data += b"\0" * (-len(data) % 8)
        descriptors.append(
            {"name": name, "dtype": a.dtype.name, "shape": list(a.shape), "offset": len(data)}
        )
        data += a.tobytes()
    text = json.dumps({"meta": meta, "arrays": descriptors}).encode()
    pad = b"\0" * (-(24 + len(text)) % 8)
    header = struct.pack("<4sBBHIIQ", b"DCLP", 2, kind, 0, len(text), 0, len(data))
    return header + text + pad + data


def bridge_command(payload):
    magic, version, kind, _flags, n, _, _ = struct.unpack_from("<4sBBHIIQ", payload)
    assert (magic, version, kind) == (b"DCLP", 2, 19)
    meta = json.loads(payload[24 : 24 + n])["meta"]
    return meta["v_mps"], meta["omega_radps"], meta["stop"]


def test_a_bridge_without_dclpp_dist_can_speak_the_format():
    ranges = np.linspace(0.5, 14.0, 540)
    valid = ranges < 10
    radial = np.zeros(540, np.float32)
    scan = decode_scan(
        bridge_frame(
            16,
            {"seq": 5, "stamp_s": 1.5},
            [("ranges_m", ranges), ("valid", valid), ("radial_velocity_mps", radial)],
        )
    )
    assert scan.seq == 5 and np.array_equal(scan.ranges_m, ranges)
    assert np.array_equal(scan.valid, valid) and scan.radial_velocity_mps.shape == (540,)
    odom = decode_odometry(
        bridge_frame(
            17,
            {
                "seq": 0,
                "stamp_s": 0.0,
                "x_m": 1.0,
                "y_m": 2.0,
                "yaw_rad": 0.1,
                "v_mps": 0.0,
                "omega_radps": 0.0,
            },
        )
    )
    assert odom.y_m == 2.0
    assert decode_goal(bridge_frame(18, {"x_m": 3.0, "y_m": 4.0})) == Goal(3.0, 4.0)
    cmd = Command(seq=1, scan_seq=5, stamp_s=1.5, v_mps=0.5, omega_radps=-0.25)
    assert bridge_command(encode_command(cmd)) == (0.5, -0.25, False)
