"""Wire format between a robot and the drive node: scan, odometry, goal in; command, status out.

Every message is a `codec` frame (magic b"DCLP", schema DRIVE_SCHEMA = 2, a kind code below, JSON metadata, raw little-endian arrays; no pickle). A robot-side bridge needs only the
24-byte header, `json` and raw float buffers. Units are in the names; frames are the robot's
odometry frame (world) and its body frame (x forward, y left).

    kind  message     meta (JSON)                                 arrays
    16    SCAN        seq (int >= 0), stamp_s (float)             ranges_m (N,) float32/64,
                                                                  valid (N,) bool; F1 also
                                                                  radial_velocity_mps (N,);
                                                                  G2 relative_velocity_body_mps
                                                                  (N, 2)
    17    ODOMETRY    seq, stamp_s, x_m, y_m, yaw_rad, v_mps,     -
                      omega_radps
    18    GOAL        x_m, y_m (odometry frame); optional         -
                      accel_v_max_mps2, accel_omega_max_radps2
    19    COMMAND     seq, scan_seq (-1: a safety stop), stamp_s  -
                      (the scan's stamp, echoed), v_mps,
                      omega_radps, stop (bool), reason (str|null)
    20    DRIVE_STATUS  JSON object, see `drive.DriveCore.status`   -

Beams are in sensor order, angles from the sidecar's angle_min_rad to angle_max_rad. A range
that is not `valid` is ignored. Decoding validates; a bad frame raises `MessageError(reason)`
(a `CodecError`), so `except CodecError as e: malformed[e.reason] += 1` covers both layers.

    frame = encode_scan(Scan(seq=0, stamp_s=t, ranges_m=r, valid=v))
    scan = decode_scan(frame)
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from dclpp_dist.transport.codec import Message, decode
from dclpp_dist.transport.codec import encode as encode_frame
from dclpp_dist.transport.messages import MessageError

DRIVE_SCHEMA = 2
"""The drive interface stays on schema 2 while the training messages moved to 3 (seals): its
frames are never sealed, so the layout is the same, and a robot's bridge need not change."""

MAX_DRIVE_BYTES = 1 * 2**20
"""Largest robot message accepted [bytes]; a 540-beam G2 scan is ~13 KB."""
MAX_BEAMS = 16_384


def _encode(kind: int, meta: Mapping[str, Any], arrays=None) -> bytes:
    return encode_frame(kind, meta, arrays, version=DRIVE_SCHEMA)


class DriveKind(enum.IntEnum):
    """Frame kind codes of the drive messages (training messages use 1-3)."""

    SCAN = 16
    ODOMETRY = 17
    GOAL = 18
    COMMAND = 19
    DRIVE_STATUS = 20


@dataclass(frozen=True)
class Scan:
    """One LiDAR scan, sensor frame; per-beam arrays (N,)."""

    seq: int
    stamp_s: float
    """Sender's clock [s]; echoed in the command (latency measurement)."""
    ranges_m: np.ndarray
    valid: np.ndarray
    radial_velocity_mps: np.ndarray | None = None
    """(N,) FMCW ṙ per beam, positive when receding (F1)."""
    relative_velocity_body_mps: np.ndarray | None = None
    """(N, 2) oracle velocity of the hit object relative to the robot, body frame (G2)."""


@dataclass(frozen=True)
class Odometry:
    """Robot pose in its odometry frame and body-frame velocity."""

    seq: int
    stamp_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    v_mps: float
    omega_radps: float


@dataclass(frozen=True)
class Goal:
    """Goal position in the odometry frame; optional acceleration limits of eq. (2)."""

    x_m: float
    y_m: float
    accel_v_max_mps2: float | None = None
    accel_omega_max_radps2: float | None = None


@dataclass(frozen=True)
class Command:
    """Velocity command: v [m/s], ω [rad/s], already clipped to the policy's limits."""

    seq: int
    scan_seq: int
    """The scan it answers; -1 for a safety stop not caused by a scan."""
    stamp_s: float
    v_mps: float
    omega_radps: float
    stop: bool = False
    reason: str | None = None


def _fail(reason: str, detail: str = "") -> MessageError:
    return MessageError(reason, detail)


def _message(payload: bytes, kind: DriveKind) -> Message:
    msg = decode(payload, max_bytes=MAX_DRIVE_BYTES, version=DRIVE_SCHEMA)
    if msg.kind != kind:
        raise _fail("wrong_kind", f"kind {msg.kind}, expected {int(kind)} ({kind.name})")
    return msg


def _int(meta: Mapping[str, Any], name: str, low: int = 0) -> int:
    value = meta.get(name)
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _fail("bad_meta", f"{name} must be an integer >= {low}, got {value!r}")
    return value


def _float(meta: Mapping[str, Any], name: str, positive: bool = False) -> float:
    value = meta.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail("bad_meta", f"{name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise _fail("bad_meta", f"{name} must be > 0, got {value!r}")
    return float(value)


def _no_arrays(msg: Message) -> None:
    if msg.arrays:
        raise _fail("unexpected_array", ", ".join(sorted(msg.arrays)))


# ---- scan ------------------------------------------------------------------------------------

_SCAN_OPTIONAL = {"radial_velocity_mps": (), "relative_velocity_body_mps": (2,)}


def encode_scan(scan: Scan) -> bytes:
    arrays = {"ranges_m": np.asarray(scan.ranges_m), "valid": np.asarray(scan.valid, bool)}
    for name in _SCAN_OPTIONAL:
        value = getattr(scan, name)
        if value is not None:
            arrays[name] = np.asarray(value)
    return _encode(DriveKind.SCAN, {"seq": scan.seq, "stamp_s": scan.stamp_s}, arrays)


def decode_scan(payload: bytes) -> Scan:
    """The validated scan; float arrays come back as float64 copies."""
    msg = _message(payload, DriveKind.SCAN)
    seq, stamp = _int(msg.meta, "seq"), _float(msg.meta, "stamp_s")
    extra = set(msg.arrays) - {"ranges_m", "valid", *_SCAN_OPTIONAL}
    if extra:
        raise _fail("unexpected_array", ", ".join(sorted(extra)))
    for name in ("ranges_m", "valid"):
        if name not in msg.arrays:
            raise _fail("missing_array", name)
    ranges, valid = msg.arrays["ranges_m"], msg.arrays["valid"]
    if ranges.dtype.kind != "f":
        raise _fail("bad_dtype", f"ranges_m is {ranges.dtype}, expected float32 or float64")
    if valid.dtype != np.bool_:
        raise _fail("bad_dtype", f"valid is {valid.dtype}, expected bool")
    n = ranges.shape[0] if ranges.ndim == 1 else -1
    if not 1 <= n <= MAX_BEAMS or valid.shape != (n,):
        raise _fail("bad_shape", f"ranges_m {ranges.shape}, valid {valid.shape}")
    ranges = ranges.astype(np.float64)
    if not np.isfinite(ranges[valid]).all():
        raise _fail("non_finite", "a valid range is not finite")
    optional = {}
    for name, trailing in _SCAN_OPTIONAL.items():
        value = msg.arrays.get(name)
        if value is None:
            optional[name] = None
            continue
        if value.dtype.kind != "f" or value.shape != (n, *trailing):
            raise _fail(
                "bad_shape", f"{name} {value.dtype} {value.shape}, expected float {(n, *trailing)}"
            )
        value = value.astype(np.float64)
        if not np.isfinite(value).all():
            raise _fail("non_finite", f"{name} is not finite")
        optional[name] = value
    return Scan(seq=seq, stamp_s=stamp, ranges_m=ranges, valid=valid.copy(), **optional)


# ---- odometry, goal --------------------------------------------------------------------------

_ODOMETRY_FLOATS = ("stamp_s", "x_m", "y_m", "yaw_rad", "v_mps", "omega_radps")


def encode_odometry(odom: Odometry) -> bytes:
    return _encode(
        DriveKind.ODOMETRY,
        {"seq": odom.seq, **{k: float(getattr(odom, k)) for k in _ODOMETRY_FLOATS}},
    )


def decode_odometry(payload: bytes) -> Odometry:
    msg = _message(payload, DriveKind.ODOMETRY)
    _no_arrays(msg)
    return Odometry(seq=_int(msg.meta, "seq"), **{k: _float(msg.meta, k) for k in _ODOMETRY_FLOATS})


def encode_goal(goal: Goal) -> bytes:
    meta: dict[str, Any] = {"x_m": float(goal.x_m), "y_m": float(goal.y_m)}
    for name in ("accel_v_max_mps2", "accel_omega_max_radps2"):
        if getattr(goal, name) is not None:
            meta[name] = float(getattr(goal, name))
    return _encode(DriveKind.GOAL, meta)


def decode_goal(payload: bytes) -> Goal:
    msg = _message(payload, DriveKind.GOAL)
    _no_arrays(msg)
    accel = {
        name: (_float(msg.meta, name, positive=True) if name in msg.meta else None)
        for name in ("accel_v_max_mps2", "accel_omega_max_radps2")
    }
    return Goal(x_m=_float(msg.meta, "x_m"), y_m=_float(msg.meta, "y_m"), **accel)


# ---- command, status -------------------------------------------------------------------------


def encode_command(cmd: Command) -> bytes:
    return _encode(
        DriveKind.COMMAND,
        {
            "seq": cmd.seq,
            "scan_seq": cmd.scan_seq,
            "stamp_s": float(cmd.stamp_s),
            "v_mps": float(cmd.v_mps),
            "omega_radps": float(cmd.omega_radps),
            "stop": cmd.stop,
            "reason": cmd.reason,
        },
    )


def decode_command(payload: bytes) -> Command:
    msg = _message(payload, DriveKind.COMMAND)
    _no_arrays(msg)
    stop, reason = msg.meta.get("stop"), msg.meta.get("reason")
    if not isinstance(stop, bool) or not (reason is None or isinstance(reason, str)):
        raise _fail("bad_meta", f"stop {stop!r}, reason {reason!r}")
    return Command(
        seq=_int(msg.meta, "seq"),
        scan_seq=_int(msg.meta, "scan_seq", low=-1),
        stamp_s=_float(msg.meta, "stamp_s"),
        v_mps=_float(msg.meta, "v_mps"),
        omega_radps=_float(msg.meta, "omega_radps"),
        stop=stop,
        reason=reason,
    )


def encode_drive_status(status: Mapping[str, Any]) -> bytes:
    return _encode(DriveKind.DRIVE_STATUS, dict(status))


def decode_drive_status(payload: bytes) -> dict[str, Any]:
    msg = _message(payload, DriveKind.DRIVE_STATUS)
    _no_arrays(msg)
    return dict(msg.meta)


__all__ = [
    "Command",
    "DriveKind",
    "Goal",
    "MAX_DRIVE_BYTES",
    "Odometry",
    "Scan",
    "decode_command",
    "decode_drive_status",
    "decode_goal",
    "decode_odometry",
    "decode_scan",
    "encode_command",
    "encode_drive_status",
    "encode_goal",
    "encode_odometry",
    "encode_scan",
]
