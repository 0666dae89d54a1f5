"""Which replay rows a resume may trust: pure arithmetic on the round-robin ring (no I/O).

A row is named by its write count `w` (the number of rows written before it); it lives at
position `w % capacity`. A checkpoint records the ring as `RingState` (rows ever written, rows
held). The replay's *fence* is a durable upper bound on every write count written so far: no
row with `w >= fence` has touched the storage. Resuming from a checkpoint keeps the rows that
existed then and that no later write can have overwritten:

    state = RingState(write_count=130, size=100, capacity=100)   # wrapped, cursor 30
    surviving_rows(state, fence=150)   # range(50, 130): rows 30..49 were overwritten since
    moves = compaction_moves(surviving_rows(state, 150), 100)    # survivors onto [0, 80)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class RingState:
    """A round-robin replay at one instant: rows ever written, rows held, rows it can hold."""

    write_count: int
    size: int
    capacity: int

    def __post_init__(self) -> None:
        if not (self.capacity > 0 and 0 <= self.size <= min(self.capacity, self.write_count)):
            raise ValueError(f"not a replay ring: {self}")

    @property
    def cursor(self) -> int:
        """Position of the next write."""
        return self.write_count % self.capacity

    def to_dict(self) -> dict[str, int]:
        return {"write_count": self.write_count, "size": self.size, "capacity": self.capacity}

    @classmethod
    def from_dict(cls, d: Any) -> RingState:
        """The state a checkpoint recorded; ValueError when it is not one."""
        if not isinstance(d, dict) or any(not isinstance(d.get(k), int) for k in _KEYS):
            raise ValueError(f"not a replay ring record: {d!r}")
        return cls(d["write_count"], d["size"], d["capacity"])


_KEYS = ("write_count", "size", "capacity")


def surviving_rows(state: RingState, fence: int) -> range:
    """Write counts of the rows held at `state` that no write below `fence` can have replaced.

    Row `w` is replaced by row `w + capacity`, so it survives iff `w + capacity >= fence`.
    """
    first = max(state.write_count - state.size, fence - state.capacity)
    return range(first, max(first, state.write_count))


def compaction_moves(rows: range, capacity: int) -> tuple[np.ndarray, np.ndarray]:
    """(from, to) positions that put the surviving `rows` on positions [0, len(rows)).

    Only rows outside [0, n) move, and only onto positions no survivor holds, so a crash part
    way leaves every survivor in place and the same moves can be made again.
    TorchRL samples positions [0, len), hence the need.
    """
    n = len(rows)
    positions = np.arange(rows.start, rows.stop, dtype=np.int64) % capacity
    held = np.zeros(capacity, dtype=bool)
    held[positions] = True
    holes = np.flatnonzero(~held[:n])
    movers = positions[positions >= n]  # oldest first: they keep their turn to be evicted
    return movers, holes


def rebased_write_count(size: int, fence: int, capacity: int) -> int:
    """The write count that puts the next write at position `size % capacity` after a
    compaction, never below `fence` (the fence only grows)."""
    return fence + (size - fence) % capacity


def next_fence(fence: int, write_count: int, rows: int, slack_rows: int) -> int | None:
    """The fence to make durable before writing `rows` rows at `write_count`, or None when the
    current one covers them. `slack_rows` spares a durable write per insert."""
    end = write_count + rows
    return None if end <= fence else end + slack_rows
