"""Status topic contract (schema 1): message construction, validation and the live table.

Every process publishes a UTF-8 JSON object on `dclpp/<run_id>/status/<role>/<id>` at least once
per second. The field lists below are the fixed contract other tools are built against.
"""

from __future__ import annotations

import json
import os
import socket
import time
from dataclasses import dataclass, field
from typing import Any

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

    def message(self, **fields: Any) -> dict[str, Any]:
        """A complete status object: the common fields plus this role's `fields`."""
        missing = [f for f in ROLE_FIELDS[self.role] if f not in fields]
        if missing:
            raise ValueError(f"status message for {self.role} lacks {missing}")
        return {
            "schema": STATUS_SCHEMA,
            "run_id": self.run_id,
            "role": self.role,
            "id": self.id,
            "host": self.host,
            "pid": self.pid,
            "time": time.time(),
            "uptime_s": time.monotonic() - self.started_monotonic,
            **fields,
        }


def encode_status(message: dict[str, Any]) -> bytes:
    return json.dumps(message, sort_keys=True).encode("utf-8")


def decode_status(payload: bytes) -> dict[str, Any] | None:
    """A status object with every required field, or None for anything else."""
    try:
        obj = json.loads(bytes(payload).decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(obj, dict) or obj.get("schema") != STATUS_SCHEMA:
        return None
    role_fields = ROLE_FIELDS.get(obj.get("role"))
    if role_fields is None or any(f not in obj for f in COMMON_FIELDS + role_fields):
        return None
    return obj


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
            f"learner {m['host']}:{m['pid']}  updates {m['updates']} ({m['updates_per_s']:.1f}/s)  "
            f"env_steps {m['env_steps']} ({m['transitions_per_s']:.1f}/s)  replay {m['replay_size']}"
            f"  version {m['policy_version']}  actors_alive {m['actors_alive']}  "
            f"utd {m['utd_ratio']:.2f}  lag {m['policy_lag_mean']:.1f}  "
            f"lost {m['transitions_lost']}  rejected {m['messages_rejected']}  "
            f"age {now - m['time']:.1f}s" + ("  RUN FINISHED" if m.get("run_finished") else "")
        )
    if not learners:
        lines.append("learner: not seen")
    header = (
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
    widths = (5, 14, 7, 6, 9, 8, 8, 7, 9, 5)
    lines.append("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    total_steps = total_rate = total_eps = 0.0
    for m in actors:
        row = (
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
        lines.append("  ".join(_fmt(v, w) for v, w in zip(row, widths)))
        total_steps += m["env_steps"]
        total_rate += m["env_steps_per_s"]
        total_eps += m["episodes"]
    lines.append(
        f"total: {len(actors)} actors  env_steps {int(total_steps)}  "
        f"{total_rate:.1f} steps/s  episodes {int(total_eps)}"
    )
    return "\n".join(lines)
