"""`BoundedQueue`: a subscription's queue of (key, payload), bounded by count and by bytes.

Both transports deliver into one: `LocalBus` from the publishing thread, `ZenohBus` from
Zenoh's network thread (a direct callback). A FIFO that is full makes `put` wait (the
publisher's backpressure: nothing is dropped); a newest-only ring drops its oldest items until
the new one fits. A single payload larger than the byte budget is still taken once the queue is
empty, or it could never be delivered.

Example:
    >>> q = BoundedQueue(capacity=256, max_bytes=64 * 2**20)
    >>> q.put(("dclpp/r/transitions/0", b"frame"))
    True
    >>> q.get(timeout_s=1.0)
    ('dclpp/r/transitions/0', b'frame')
"""

from __future__ import annotations

import collections
import threading
import time

DEFAULT_MAX_BYTES = 64 * 2**20
"""Byte budget of a subscription that names none [bytes]: one largest frame `codec` accepts."""


class BoundedQueue:
    """(key, payload) pairs in arrival order; at most `capacity` items and `max_bytes` of
    payload, except one oversized payload alone."""

    def __init__(self, capacity: int, max_bytes: int = DEFAULT_MAX_BYTES, newest_only=False):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if max_bytes < 1:
            raise ValueError(f"max_bytes must be >= 1, got {max_bytes}")
        self.capacity, self.max_bytes, self.newest_only = capacity, max_bytes, newest_only
        self._items: collections.deque[tuple[str, bytes]] = collections.deque()
        self._bytes = 0
        self._cond = threading.Condition()
        self.closed = False

    @property
    def queued_bytes(self) -> int:
        """Payload bytes waiting now."""
        return self._bytes

    def __len__(self) -> int:
        return len(self._items)

    def _full_for(self, size: int) -> bool:
        items = self._items
        return bool(items) and (len(items) >= self.capacity or self._bytes + size > self.max_bytes)

    def put(self, item: tuple[str, bytes], wait: bool = True, timeout_s: float | None = None):
        """Queue `item`; returns False if it was not (closed, or full and `wait` False).

        A full FIFO waits for room, forever or `timeout_s` (then TimeoutError); a ring makes
        room by dropping its oldest items."""
        size = len(item[1])
        with self._cond:
            if self.closed:
                return False
            if self._full_for(size):
                if self.newest_only:
                    while self._full_for(size):
                        self._bytes -= len(self._items.popleft()[1])
                elif not wait:
                    return False
                else:
                    deadline = None if timeout_s is None else time.monotonic() + timeout_s
                    while self._full_for(size) and not self.closed:
                        left = None if deadline is None else deadline - time.monotonic()
                        if left is not None and left <= 0:
                            raise TimeoutError(f"queue full for {timeout_s} s")
                        self._cond.wait(left)
                    if self.closed:
                        return False
            self._items.append(item)
            self._bytes += size
            self._cond.notify_all()
            return True

    def _pop(self) -> tuple[str, bytes]:
        item = self._items.popleft()
        self._bytes -= len(item[1])
        self._cond.notify_all()
        return item

    def try_get(self) -> tuple[str, bytes] | None:
        with self._cond:
            return self._pop() if self._items else None

    def get(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next item, waiting up to `timeout_s`; None on timeout or once closed."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not self._items and not self.closed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._pop() if self._items else None

    def close(self) -> None:
        """Drop what waits and release every waiting `put` and `get`."""
        with self._cond:
            self.closed = True
            self._items.clear()
            self._bytes = 0
            self._cond.notify_all()
