"""The status view of a large fleet: the learner, one row per host, the k slowest actors, totals.

`format_table` prints one row per actor: right for a handful, unreadable for hundreds.
`format_view` switches to `format_summary` above `FULL_TABLE_MAX_ACTORS`; the summary's length
is bounded (`HOST_ROWS` hosts, `SLOWEST_ROWS` actors) whatever the fleet size, and its cost is
one pass over the newest status of each process.
"""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

from dclpp_dist.runtime.status import format_table

FULL_TABLE_MAX_ACTORS = 32
HOST_ROWS = 20
SLOWEST_ROWS = 5
STALE_S = 3.0
"""An actor whose newest status is older than this is counted stale [s]."""


def format_view(messages: dict[str, dict[str, Any]], now: float | None = None) -> str:
    """`format_table` for a small run, `format_summary` for a large one."""
    actors = sum(1 for m in messages.values() if m["role"] == "actor")
    if actors <= FULL_TABLE_MAX_ACTORS:
        return format_table(messages, now)
    return format_summary(messages, now)


def format_summary(
    messages: dict[str, dict[str, Any]],
    now: float | None = None,
    host_rows: int = HOST_ROWS,
    slowest_rows: int = SLOWEST_ROWS,
) -> str:
    """Learner line(s), per-host rows (most actors first), the slowest actors, then totals."""
    now = time.time() if now is None else now
    learners = {k: m for k, m in messages.items() if m["role"] == "learner"}
    actors = [m for m in messages.values() if m["role"] == "actor"]
    lines = format_table(learners, now).splitlines()[: max(len(learners), 1)]
    hosts: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for m in actors:
        hosts[m["host"]].append(m)
    header = (
        "host",
        "actors",
        "stale",
        "paused",
        "steps/s",
        "sent",
        "episodes",
        "versions",
        "age_max_s",
    )
    widths = (24, 6, 5, 6, 9, 11, 8, 11, 9)
    lines.append("  ".join(h.rjust(w) for h, w in zip(header, widths)))
    ordered = sorted(hosts.items(), key=lambda kv: (-len(kv[1]), kv[0]))
    for host, group in ordered[:host_rows]:
        versions = [m["policy_version"] for m in group]
        row = (
            host,
            len(group),
            sum(now - m["time"] > STALE_S for m in group),
            sum(bool(m.get("paused")) for m in group),
            f"{sum(m['env_steps_per_s'] for m in group):.1f}",
            sum(m["transitions_sent"] for m in group),
            sum(m["episodes"] for m in group),
            f"{min(versions)}-{max(versions)}",
            f"{max(now - m['time'] for m in group):.1f}",
        )
        lines.append("  ".join(str(v)[-w:].rjust(w) for v, w in zip(row, widths)))
    if len(ordered) > host_rows:
        rest = [m for _, g in ordered[host_rows:] for m in g]
        lines.append(f"... and {len(ordered) - host_rows} more hosts ({len(rest)} actors)")
    slowest = sorted(actors, key=lambda m: (m["env_steps_per_s"], m["id"]))[:slowest_rows]
    if slowest:
        lines.append(
            "slowest: "
            + "  ".join(f"{m['id']}@{m['host']} {m['env_steps_per_s']:.1f}/s" for m in slowest)
        )
    stale = sum(now - m["time"] > STALE_S for m in actors)
    lines.append(
        f"total: {len(actors)} actors on {len(hosts)} hosts ({stale} stale)  "
        f"env_steps {sum(m['env_steps'] for m in actors)}  "
        f"{sum(m['env_steps_per_s'] for m in actors):.1f} steps/s  "
        f"episodes {sum(m['episodes'] for m in actors)}"
    )
    return "\n".join(lines)
