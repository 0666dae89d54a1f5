"""`LocalBus`: the `bus.Bus` protocol in one process (serial mode, unit tests); thread-safe.

Several LocalBus objects may share one in-process network (`bus.connect()`), like Zenoh
sessions: closing one withdraws only its own subscriptions, queryables and liveliness tokens.

Pitfall: `put` blocks while a FIFO subscription is full (by count or by bytes), exactly like
Zenoh's BLOCK. In a
single-threaded serial loop, drain subscriptions before they fill (or give them room for a
whole round); after `block_timeout_s` a blocked put raises TimeoutError instead of hanging.

Example:
    >>> learner = LocalBus()
    >>> actor = learner.connect()
    >>> sub = learner.subscribe("dclpp/r/transitions/*", capacity=4)
    >>> actor.put("dclpp/r/transitions/0", b"frame")
    >>> sub.try_recv()
    ('dclpp/r/transitions/0', b'frame')
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from dclpp_dist.transport.bounded_queue import DEFAULT_MAX_BYTES, BoundedQueue
from dclpp_dist.transport.bus import BusClosed
from dclpp_dist.transport.keys import matches


class _Network:
    """What the sessions of one process share."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.subscriptions: list[LocalSubscription] = []
        self.servers: list[_Server] = []
        self.tokens: list[_Token] = []
        self.generation = 0
        """Bumped whenever a token comes or goes (under `lock`)."""


class LocalSubscription:
    """A `BoundedQueue` of (key, payload): FIFO with backpressure or newest-only ring."""

    def __init__(
        self,
        owner: LocalBus,
        key_expr: str,
        capacity: int,
        newest_only: bool,
        max_bytes: int = DEFAULT_MAX_BYTES,
    ):
        self.key_expr = key_expr
        self._owner = owner
        self._queue = BoundedQueue(capacity, max_bytes, newest_only)

    def _deliver(self, key: str, payload: bytes, wait: bool, timeout_s: float) -> None:
        try:
            # Not waiting, a full FIFO drops the payload, as Zenoh's DROP would.
            self._queue.put((key, payload), wait=wait, timeout_s=timeout_s)
        except TimeoutError:
            raise TimeoutError(
                f"subscriber of {self.key_expr!r} stalled for {timeout_s} s"
            ) from None

    def try_recv(self) -> tuple[str, bytes] | None:
        return self._queue.try_get()

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        return self._queue.get(timeout_s)

    def close(self) -> None:
        self._queue.close()
        self._owner._forget(self)


class _Server:
    def __init__(self, owner: LocalBus, key: str, get_payload: Callable[[], bytes | None]):
        self.key, self.get_payload, self._owner = key, get_payload, owner

    def close(self) -> None:
        self._owner._forget(self)


class _Token:
    def __init__(self, owner: LocalBus, key: str):
        self.key, self._owner = key, owner

    def close(self) -> None:
        self._owner._forget(self)


class LocalAliveWatcher:
    """Live tokens under a key expression, read from the shared network on each call."""

    def __init__(self, network: _Network, key_expr: str):
        self._network, self.key_expr, self._closed = network, key_expr, False

    def alive(self) -> set[str]:
        if self._closed:
            return set()
        with self._network.lock:
            return {t.key for t in self._network.tokens if matches(self.key_expr, t.key)}

    @property
    def generation(self) -> int:
        """Changes whenever a token of the network comes or goes."""
        return self._network.generation

    def close(self) -> None:
        self._closed = True


class LocalBus:
    """An in-process session; `connect()` opens another session on the same network."""

    def __init__(self, block_timeout_s: float = 600.0, _network: _Network | None = None):
        self._network = _network or _Network()
        self._block_timeout_s = block_timeout_s
        self._closed = False

    def connect(self) -> LocalBus:
        """Another session on this bus's in-process network."""
        return LocalBus(self._block_timeout_s, self._network)

    def put(self, key: str, payload: bytes) -> None:
        self._publish(key, payload, wait=True)

    def put_latest(self, key: str, payload: bytes) -> None:
        self._publish(key, payload, wait=False)

    def has_subscribers(self, key: str) -> bool:
        with self._network.lock:
            return any(matches(s.key_expr, key) for s in self._network.subscriptions)

    def subscribe(
        self,
        key_expr: str,
        capacity: int,
        newest_only: bool = False,
        max_bytes: int = DEFAULT_MAX_BYTES,
    ) -> LocalSubscription:
        self._check_open()
        sub = LocalSubscription(self, key_expr, capacity, newest_only, max_bytes)
        with self._network.lock:
            self._network.subscriptions.append(sub)
        return sub

    def serve(self, key: str, get_payload: Callable[[], bytes | None]) -> _Server:
        self._check_open()
        server = _Server(self, key, get_payload)
        with self._network.lock:
            self._network.servers.append(server)
        return server

    def query(self, key: str, timeout_s: float) -> bytes | None:
        self._check_open()
        with self._network.lock:
            servers = [
                s for s in self._network.servers if matches(s.key, key) or matches(key, s.key)
            ]
        for server in servers:
            payload = server.get_payload()
            if payload is not None:
                return bytes(payload)
        return None

    def declare_alive(self, key: str) -> _Token:
        self._check_open()
        token = _Token(self, key)
        with self._network.lock:
            self._network.tokens.append(token)
            self._network.generation += 1
        return token

    def watch_alive(self, key_expr: str) -> LocalAliveWatcher:
        self._check_open()
        return LocalAliveWatcher(self._network, key_expr)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        with self._network.lock:
            mine = [s for s in self._network.subscriptions if s._owner is self]
            self._network.servers = [s for s in self._network.servers if s._owner is not self]
            self._network.tokens = [t for t in self._network.tokens if t._owner is not self]
            self._network.generation += 1
        for sub in mine:
            sub.close()

    def _publish(self, key: str, payload: bytes, wait: bool) -> None:
        self._check_open()
        payload = bytes(payload)  # a later change to the caller's buffer must not show
        with self._network.lock:
            targets = [s for s in self._network.subscriptions if matches(s.key_expr, key)]
        for sub in targets:  # outside the lock: a blocked put must not freeze the network
            sub._deliver(key, payload, wait, self._block_timeout_s)

    def _forget(self, item: object) -> None:
        with self._network.lock:
            for registry in (
                self._network.subscriptions,
                self._network.servers,
                self._network.tokens,
            ):
                if item in registry:
                    registry.remove(item)
                    if registry is self._network.tokens:
                        self._network.generation += 1

    def _check_open(self) -> None:
        if self._closed:
            raise BusClosed("this LocalBus is closed")
