"""Status topic contract (schema 1): message construction, validation and the live table.

Every process publishes a UTF-8 JSON object on `dclpp/<run_id>/status/<role>/<id>` at least once
per second. The field lists below are the fixed contract other tools are built against.

Received statuses are input from the network: `read_status` checks the type and range of every
field it knows (`FIELD_RULES`; unknown fields are ignored, so that fields can be added) and
raises `StatusError(reason)` for anything else; `decode_status` is the same, None for invalid.

With credentials a status carries one more field, `seal` = {"scheme", "sender", "tag" (hex)}:
a tag of the run's secret or the sender's Ed25519 key over the run id, the status key and the
canonical JSON of every other field (`codec.sealed_message` under STATUS_DOMAIN), so a status
is valid on its own key of its own run only. `status_seq` counts a process's statuses, so a
receiver can refuse an older one sent again. Readers without credentials ignore both fields.

Inside a Slurm job step a status carries `slurm_node` and `slurm_job` too (the node's name, which
`host` does not give where several "nodes" share a host, and the job or `<array>_<task>` id).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from dclpp_dist.transport.codec import TAG_BYTES, Check, CodecError, Seal, sealed_message
from dclpp_dist.transport.keys import MAX_ID, valid_run_id

STATUS_SCHEMA = 1
COMMON_FIELDS = ("schema", "run_id", "role", "id", "host", "pid", "time", "uptime_s")
ACTOR_FIELDS = (
    "env_steps",
    "env_steps_per_s",
    "episodes",
    "policy_version",
    "transitions_sent",
    "mode",
)
LEARNER_FIELDS = (
    "updates",
    "updates_per_s",
    "env_steps",
    "transitions_per_s",
    "replay_size",
    "policy_version",
    "actors_alive",
    "transitions_lost",
    "messages_rejected",
    "utd_ratio",
    "policy_lag_mean",
)
ROLE_FIELDS = {"actor": ACTOR_FIELDS, "learner": LEARNER_FIELDS}


class RateMeter:
    """Rate of a cumulative counter over a sliding window of about `window_s` seconds."""

    def __init__(self, window_s: float = 5.0):
        self.window_s = window_s
        self._samples: list[tuple[float, float]] = []

    def update(self, count: float, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        self._samples.append((now, count))
        while len(self._samples) > 2 and now - self._samples[1][0] >= self.window_s:
            self._samples.pop(0)
        (t0, c0), (t1, c1) = self._samples[0], self._samples[-1]
        return (c1 - c0) / (t1 - t0) if t1 > t0 else 0.0


@dataclass
class StatusPublisherState:
    """The common fields of one process, filled once at start."""

    run_id: str
    role: str
    id: int
    started_monotonic: float = field(default_factory=time.monotonic)
    host: str = field(default_factory=socket.gethostname)
    pid: int = field(default_factory=os.getpid)
    sent: int = 0
    """Statuses made so far (the next one's `status_seq`)."""
    slurm: dict[str, str] = field(default_factory=lambda: slurm_status_fields(os.environ))
    """`slurm_node`, `slurm_job` inside a Slurm job step, else empty."""

    def message(self, **fields: Any) -> dict[str, Any]:
        """A complete status object: the common fields plus this role's `fields`."""
        missing = [f for f in ROLE_FIELDS[self.role] if f not in fields]
        if missing:
            raise ValueError(f"status message for {self.role} lacks {missing}")
        self.sent += 1
        return {
            "status_seq": self.sent - 1,
            "schema": STATUS_SCHEMA,
            "run_id": self.run_id,
            "role": self.role,
            "id": self.id,
            "host": self.host,
            "pid": self.pid,
            "time": time.time(),
            "uptime_s": time.monotonic() - self.started_monotonic,
            **self.slurm,
            **fields,
        }


def slurm_status_fields(environ) -> dict[str, str]:
    """`slurm_node` and `slurm_job` of this process inside a Slurm job, else {}."""
    from dclpp_dist.runtime.slurm_env import slurm_ids

    ids = slurm_ids(environ)
    return {f"slurm_{k}": str(ids[k]) for k in ("node", "job") if ids.get(k)}


STATUS_DOMAIN = b"dclpp-status-1\0"
"""Prefix of what a status seal signs: never the same bytes as a frame's seal."""


def _canonical(message: dict[str, Any]) -> bytes:
    body = {k: v for k, v in message.items() if k != "seal"}
    return json.dumps(body, sort_keys=True, separators=(",", ":")).encode("utf-8")


def encode_status(message: dict[str, Any], seal: Seal | None = None) -> bytes:
    """The JSON payload of `message`; with `seal`, plus its `seal` field (module docstring)."""
    if seal is None:
        return json.dumps(message, sort_keys=True).encode("utf-8")
    signed = sealed_message(
        seal.run_id, seal.key, hashlib.sha256(_canonical(message)).digest(), STATUS_DOMAIN
    )
    tag = seal.signer.sign(signed)
    stamp = {"scheme": seal.signer.scheme, "sender": seal.signer.sender, "tag": tag.hex()}
    return json.dumps({**message, "seal": stamp}, sort_keys=True).encode("utf-8")


def verify_status(message: dict[str, Any], check: Check) -> str:
    """The verified sender of a status read by `read_status`, or StatusError: missing_tag,
    bad_seal, unknown_sender, bad_tag."""
    stamp = message.get("seal")
    if stamp is None:
        raise StatusError("missing_tag")
    if not (
        isinstance(stamp, dict)
        and set(stamp) == {"scheme", "sender", "tag"}
        and stamp["scheme"] in TAG_BYTES
        and not isinstance(stamp["scheme"], bool)
        and isinstance(stamp["sender"], str)
        and isinstance(stamp["tag"], str)
        and len(stamp["tag"]) == 2 * TAG_BYTES[stamp["scheme"]]
    ):
        raise StatusError("bad_seal")
    try:
        tag = bytes.fromhex(stamp["tag"])
        signed = sealed_message(
            check.run_id, check.key, hashlib.sha256(_canonical(message)).digest(), STATUS_DOMAIN
        )
    except (ValueError, CodecError):
        raise StatusError("bad_seal") from None
    reason = check.verifier.verify(stamp["scheme"], stamp["sender"], signed, tag)
    if reason:
        raise StatusError(reason)
    return stamp["sender"]


MAX_STATUS_BYTES = 64 * 1024
"""A larger status payload is refused unread (a real one is under 2 KB)."""
MAX_COUNT = 2**63 - 1
STATUS_REASONS = (
    "oversized",
    "bad_json",
    "unknown_schema",
    "bad_status",
    "missing_tag",
    "bad_seal",
    "unknown_sender",
    "bad_tag",
)
"""Every `StatusError.reason`."""


class StatusError(ValueError):
    """A received status that is not a valid status object; `reason` is one of STATUS_REASONS."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


def _integer(low: int, high: int = MAX_COUNT) -> Callable[[Any], bool]:
    def ok(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool) and low <= v <= high

    return ok


def _number(low: float = -math.inf, high: float = math.inf) -> Callable[[Any], bool]:
    def ok(v: Any) -> bool:
        return (
            isinstance(v, (int, float))
            and not isinstance(v, bool)
            and math.isfinite(v)
            and low <= v <= high
        )

    return ok


def _text(max_chars: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, str) and len(v) <= max_chars


def _flag(v: Any) -> bool:
    return isinstance(v, bool)


def _reasons(v: Any) -> bool:
    return (
        isinstance(v, dict)
        and len(v) <= 256
        and all(_text(64)(k) and _integer(0)(n) for k, n in v.items())
    )


_COUNT = _integer(0)
_RATE = _number()
COMMON_RULES: dict[str, Callable[[Any], bool]] = {
    "schema": lambda v: v == STATUS_SCHEMA and not isinstance(v, bool),
    "run_id": valid_run_id,
    "role": lambda v: v in ROLE_FIELDS,
    "id": _integer(0, MAX_ID),
    "host": _text(255),
    "pid": _integer(0, 2**32),
    "time": _number(),
    "uptime_s": _number(0.0),
    "status_seq": _COUNT,
    "slurm_node": _text(255),
    "slurm_job": _text(64),
}
FIELD_RULES: dict[str, dict[str, Callable[[Any], bool]]] = {
    "actor": {
        "env_steps": _COUNT,
        "env_steps_per_s": _RATE,
        "episodes": _COUNT,
        "policy_version": _integer(-1),
        "transitions_sent": _COUNT,
        "mode": _text(32),
        # Extras: checked when present.
        "policy_epoch": _COUNT,
        "task_seed": lambda v: v is None or _integer(-MAX_COUNT)(v),
        "incarnation": _integer(0, 2**64 - 1),
        "paused": _flag,
        "learner_alive": _flag,
        "learner_silent": _flag,
        "learner_unheard_s": _number(0.0),
        "run_finished": _flag,
        "weights_rejected": _COUNT,
        "control_rejected": _COUNT,
    },
    "learner": {
        "updates": _COUNT,
        "updates_per_s": _RATE,
        "env_steps": _COUNT,
        "transitions_per_s": _RATE,
        "replay_size": _COUNT,
        "policy_version": _integer(-1),
        "actors_alive": _COUNT,
        "transitions_lost": _COUNT,
        "messages_rejected": _COUNT,
        "utd_ratio": _RATE,
        "policy_lag_mean": _RATE,
        # Extras: checked when present.
        "policy_epoch": _COUNT,
        "utd_lag_updates": _RATE,
        "utd_error_buffer_updates": _RATE,
        "episodes": _COUNT,
        "success_rate_recent": _number(0.0, 1.0),
        "warm_start_done": _flag,
        "actor_restarts": _COUNT,
        "paused_collection": _flag,
        "run_finished": _flag,
        "rejected_by_reason": _reasons,
    },
}
"""Per role: the check of every field this build knows (the contract's and the extras)."""


def read_status(payload: bytes) -> dict[str, Any]:
    """The status object in `payload`, every known field type- and range-checked; StatusError
    naming the first problem otherwise. Fields this build does not know are kept unchecked."""
    raw = bytes(payload)
    if len(raw) > MAX_STATUS_BYTES:
        raise StatusError("oversized", f"{len(raw)} bytes > {MAX_STATUS_BYTES}")
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError):
        raise StatusError("bad_json") from None
    if not isinstance(obj, dict):
        raise StatusError("bad_json", "not a JSON object")
    if obj.get("schema") != STATUS_SCHEMA or isinstance(obj.get("schema"), bool):
        raise StatusError("unknown_schema", f"schema {str(obj.get('schema'))[:20]}")
    role = obj.get("role")
    if role not in ROLE_FIELDS:
        raise StatusError("bad_status", f"role {str(role)[:20]!r}")
    for name in COMMON_FIELDS + ROLE_FIELDS[role]:
        if name not in obj:
            raise StatusError("bad_status", f"{name} missing")
    rules = {**COMMON_RULES, **FIELD_RULES[role]}
    for name, ok in rules.items():
        if name in obj and not ok(obj[name]):
            raise StatusError("bad_status", f"{name} = {str(obj[name])[:40]}")
    return obj


def decode_status(payload: bytes) -> dict[str, Any] | None:
    """A valid status object (`read_status`), or None for anything else."""
    try:
        return read_status(payload)
    except StatusError:
        return None


def _fmt(value: Any, width: int) -> str:
    if isinstance(value, float):
        text = f"{value:.1f}"
    else:
        text = str(value)
    return text[:width].rjust(width)


def format_table(messages: dict[str, dict[str, Any]], now: float | None = None) -> str:
    """A plain-text table: one row per process, then actor totals."""
    now = time.time() if now is None else now
    lines = []
    learners = [m for m in messages.values() if m["role"] == "learner"]
    actors = sorted((m for m in messages.values() if m["role"] == "actor"), key=lambda m: m["id"])
    for m in learners:
        lines.append(
            f"learner {m['host']}:{m['pid']}"
            + (f" (node {m['slurm_node']})" if m.get("slurm_node") else "")
            + f"  updates {m['updates']} ({m['updates_per_s']:.1f}/s)  "
            f"env_steps {m['env_steps']} ({m['transitions_per_s']:.1f}/s)  replay {m['replay_size']}"
            f"  version {m['policy_version']}  actors_alive {m['actors_alive']}  "
            f"utd {m['utd_ratio']:.2f}  lag {m['policy_lag_mean']:.1f}  "
            f"lost {m['transitions_lost']}  rejected {m['messages_rejected']}  "
            f"age {now - m['time']:.1f}s" + ("  RUN FINISHED" if m.get("run_finished") else "")
        )
    if not learners:
        lines.append("learner: not seen")
    header: tuple[str, ...] = (
        "actor",
        "host",
        "pid",
        "mode",
        "steps",
        "steps/s",
        "episodes",
        "version",
        "sent",
        "age_s",
    )
    widths: tuple[int, ...] = (5, 14, 7, 6, 9, 8, 8, 7, 9, 5)
    # Inside Slurm several "nodes" can share a host name: show the node where there is one.
    nodes = any(m.get("slurm_node") for m in actors)
    if nodes:
        header, widths = (*header[:2], "node", *header[2:]), (*widths[:2], 10, *widths[2:])
    lines.append("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    total_steps = total_rate = total_eps = 0.0
    for m in actors:
        row: tuple[Any, ...] = (
            m["id"],
            m["host"],
            m["pid"],
            m["mode"],
            m["env_steps"],
            m["env_steps_per_s"],
            m["episodes"],
            m["policy_version"],
            m["transitions_sent"],
            now - m["time"],
        )
        if nodes:
            row = (*row[:2], m.get("slurm_node", "-"), *row[2:])
        lines.append("  ".join(_fmt(v, w) for v, w in zip(row, widths)))
        total_steps += m["env_steps"]
        total_rate += m["env_steps_per_s"]
        total_eps += m["episodes"]
    lines.append(
        f"total: {len(actors)} actors  env_steps {int(total_steps)}  "
        f"{total_rate:.1f} steps/s  episodes {int(total_eps)}"
    )
    return "\n".join(lines)
