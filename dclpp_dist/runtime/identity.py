"""Actor identity in a run: ids drawn collision-free, explicit ids refused when already alive,
and a fresh task stream for every actor process.

    taken = alive_actor_ids(bus, keys)
    actor_id = draw_actor_id(taken, random.SystemRandom())   # no --actor-id-base
    if explicit_id in taken: refuse (one line, exit 2)
"""

from __future__ import annotations

import secrets
from typing import Protocol

AUTO_ID_LOW = 1_000_000
"""Drawn ids lie in [AUTO_ID_LOW, AUTO_ID_HIGH): explicit --actor-id-base ranges stay below."""
AUTO_ID_HIGH = 2**53
"""Exact in every JSON reader (a double's integer range)."""
EXIT_ID_TAKEN = 2
"""Exit code of an actor process whose explicit id is already alive in the run."""


class RandomInts(Protocol):
    def randrange(self, start: int, stop: int) -> int: ...


def draw_actor_id(taken: set[int], rng: RandomInts) -> int:
    """An id in [AUTO_ID_LOW, AUTO_ID_HIGH) not in `taken` (ids alive in the run now).

    Two actors drawing at the same moment collide with probability ~1e-16 per pair.
    """
    while True:
        candidate = rng.randrange(AUTO_ID_LOW, AUTO_ID_HIGH)
        if candidate not in taken:
            return candidate


def new_task_stream() -> int:
    """A random task-stream id > 0 for one actor process (0 is serial mode's stream)."""
    return secrets.randbits(62) + 1


def alive_actor_ids(bus, keys) -> set[int]:
    """Ids whose liveliness token is declared in the run now (the learner must be reachable)."""
    from dclpp_dist.transport.keys import KeyFormatError

    watcher = bus.watch_alive(keys.alive_all())
    try:
        ids = set()
        for key in watcher.alive():
            try:
                role, ident = keys.parse_alive(key)
            except KeyFormatError:
                continue
            if role == "actor":
                ids.add(ident)
        return ids
    finally:
        watcher.close()
