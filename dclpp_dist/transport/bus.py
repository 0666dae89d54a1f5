"""The message bus both transports implement: `ZenohBus` (processes, hosts) and `LocalBus` (serial).

Payloads are opaque bytes (frames of `codec`); keys come from `keys.Keys`. Delivery runs on the
transport's own thread into a bounded channel per subscription; the consumer drains it with
`try_recv()` in its own loop, so no Python work ever runs on the delivery thread.

    put(key, payload)         reliable, blocks when a FIFO subscriber is full (backpressure):
                              transitions, control
    put_latest(key, payload)  never waits, may drop at saturation: repeated newest-wins state
                              (status, weights: a slow actor must not stall the learner)
    subscribe(expr, n)        FIFO of n items and `max_bytes` of payload (the publisher waits
                              when full); `newest_only=True` keeps the newest that fit and
                              drops older ones (weights, status)
    serve(key, fn)/query      request/reply, e.g. the newest weights for a late joiner
    declare_alive/watch_alive liveliness: membership that follows process lifetime

Example (learner and one actor):
    >>> keys = Keys("run1")
    >>> chunks = learner_bus.subscribe(keys.transitions_all(), capacity=256)
    >>> serving = learner_bus.serve(keys.weights_latest(), lambda: latest_frame)
    >>> actors = learner_bus.watch_alive(keys.alive_all())
    >>> actor_bus.declare_alive(keys.alive("actor", 3))
    >>> actor_bus.put(keys.transitions(3), encode_transitions(chunk))
    >>> while (item := chunks.try_recv()) is not None:
    ...     key, payload = item
    >>> sorted(actors.alive())
    ['dclpp/run1/alive/actor/3']
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol


class BusError(RuntimeError):
    """The transport failed: cannot open a session, bad key expression, closed link."""


class BusClosed(BusError):
    """An operation on a closed bus."""


class Handle(Protocol):
    """Something declared on a bus (queryable, liveliness token); `close()` withdraws it."""

    def close(self) -> None: ...


class Subscription(Protocol):
    """Received (key, payload) pairs in arrival order; bounded."""

    def try_recv(self) -> tuple[str, bytes] | None:
        """The next pair if one is waiting, else None (also once closed)."""

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        """The next pair, waiting up to `timeout_s`; None on timeout."""

    def close(self) -> None: ...


class AliveWatcher(Protocol):
    """The liveliness keys currently declared under a key expression."""

    def alive(self) -> set[str]:
        """Keys of the tokens alive now."""

    @property
    def generation(self) -> int:
        """A number that changes whenever the set may have (liveliness events)."""

    def close(self) -> None: ...


class Bus(Protocol):
    """Publish, subscribe, request/reply and liveliness over key expressions."""

    def put(self, key: str, payload: bytes) -> None:
        """Reliable delivery; waits while a FIFO subscriber is full."""

    def put_latest(self, key: str, payload: bytes) -> None:
        """Best-effort delivery that never waits; may drop under congestion."""

    def has_subscribers(self, key: str) -> bool:
        """Whether any subscriber currently matches `key` (e.g. wait for the learner)."""

    def subscribe(
        self, key_expr: str, capacity: int, newest_only: bool = False, max_bytes: int = ...
    ) -> Subscription:
        """A subscription bounded by `capacity` items and `max_bytes` of payload (default
        `bounded_queue.DEFAULT_MAX_BYTES`): FIFO with backpressure, or the newest that fit."""

    def serve(self, key: str, get_payload: Callable[[], bytes | None]) -> Handle:
        """Answer queries on `key` with `get_payload()` (None: no answer)."""

    def query(self, key: str, timeout_s: float) -> bytes | None:
        """The first answer to a query on `key`, or None if none came within `timeout_s`."""

    def declare_alive(self, key: str) -> Handle:
        """A liveliness token alive until closed or until this bus (or its process) dies."""

    def watch_alive(self, key_expr: str) -> AliveWatcher:
        """Follow the tokens under `key_expr`, starting with those already alive."""

    def close(self) -> None:
        """Withdraw everything declared on this bus; idempotent."""
