"""`ZenohBus`: the `bus.Bus` protocol over Eclipse Zenoh; the only module that imports zenoh.

The learner opens a `peer` listening on an endpoint; actors (and `status`) open `client`s that
connect to it and retry forever, so actors may start first. Clients reach each other through
the peer. Defaults are made safe: explicit endpoints, no multicast scouting, a
`wait_before_close` for BLOCK (20 s) longer than the lease, no shared memory (which would
flatter same-host benchmarks).

Pitfalls (see shared/notes/zenoh.md): never fork after a session was opened (use the spawn
start method and open the session in the child); DROP loses data silently at saturation (only
`put_latest` uses it); a subscription's queue is bounded by bytes as well as count (see
`ZenohSubscription`); a stalled FIFO reader holds back publishers until `wait_before_close`,
then Zenoh closes the link and later puts are lost: sequence numbers count that loss. A put
waiting for room holds its priority queue's lock, and closing the link (a lease that expired in a
partition) takes that lock: the link, and the client's reconnection, wait until the put's
`wait_before_close` runs out (seen: 600 s froze an actor for 10 min after a 10 s partition).

Example:
    >>> learner = ZenohBus.open("peer", listen=["tcp/127.0.0.1:7447"])
    >>> actor = ZenohBus.open("client", connect=["tcp/127.0.0.1:7447"])
    >>> sub = learner.subscribe("dclpp/r/transitions/*", capacity=256)
    >>> actor.put("dclpp/r/transitions/0", frame)
    >>> sub.recv(timeout_s=1.0)
    ('dclpp/r/transitions/0', b'...')
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import zenoh
from zenoh.handlers import Callback

from dclpp_dist.transport.bounded_queue import DEFAULT_MAX_BYTES, BoundedQueue
from dclpp_dist.transport.bus import BusClosed, BusError

MODES = ("peer", "client", "router")
CLIENT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}
"""How often a client retries its connection [ms]: it picks up a late learner within ~1 s."""
RECHECK_TIMEOUT_S = 0.5
"""Longest a liveliness get that rechecks a withdrawn key runs [s] (nobody waits for it)."""


def _json(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def _file_keys(path: str | None) -> set[str]:
    """Names used as keys in a JSON5 file, comments removed (a cheap 'does the file set it')."""
    if not path:
        return set()
    text = Path(path).read_text(encoding="utf-8", errors="replace")
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    text = re.sub(r"//[^\n]*", " ", text)
    return set(re.findall(r"""["']?([A-Za-z_][A-Za-z0-9_]*)["']?\s*:""", text))


def _set_unless_file_set(
    config: zenoh.Config,
    pristine: zenoh.Config,
    key: str,
    value: Any,
    file_keys: set[str],
    marker: str | None = None,
) -> None:
    """Insert our `value` at `key` unless the file set it: a value other than Zenoh's default,
    or a `marker` key named in the file (a file may repeat a default, e.g. shared memory on)."""
    if marker in file_keys or _json(config, key) != _json(pristine, key):
        return
    config.insert_json5(key, json.dumps(value))


PLACEHOLDER_PASSWORD = "CHANGE-ME"
"""The password the shipped configs/zenoh/ files carry until the user picks one."""


def _refuse_placeholder_password(config: zenoh.Config, config_file: str | None) -> None:
    """A shipped usrpwd file left as shipped would make its access control worthless: refuse."""
    password = _json(config, "transport/auth/usrpwd/password")
    dictionary = _json(config, "transport/auth/usrpwd/dictionary_file")
    users = []
    if dictionary:
        try:
            lines = Path(dictionary).read_text(encoding="utf-8", errors="replace").splitlines()
        except OSError as exc:
            raise BusError(
                f"zenoh config {config_file!r}: cannot read its user dictionary: {exc}"
            ) from None
        users = [
            u
            for u, _, pw in (ln.strip().partition(":") for ln in lines)
            if pw.strip() == PLACEHOLDER_PASSWORD
        ]
    if password == PLACEHOLDER_PASSWORD:
        user = _json(config, "transport/auth/usrpwd/user")
        raise BusError(
            f"zenoh config {config_file!r}: the password of user {user!r} is still "
            f"{PLACEHOLDER_PASSWORD!r}; set it to that user's password in the router's dictionary"
        )
    if users:
        raise BusError(
            f"zenoh config {config_file!r}: user(s) {', '.join(users)} in {dictionary} still "
            f"have the password {PLACEHOLDER_PASSWORD!r}; choose one for each"
        )


def make_config(
    mode: str,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    config_file: str | None = None,
    wait_before_close_ms: int = 20_000,
    shared_memory: bool = False,
    connect_timeout_ms: int = -1,
) -> zenoh.Config:
    """The session config: `config_file` (JSON5) if any, our safety keys on top where unset."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    pristine = zenoh.Config()
    try:
        config = zenoh.Config.from_file(config_file) if config_file else zenoh.Config()
        file_keys = _file_keys(config_file)
    except (zenoh.ZError, OSError) as exc:
        raise BusError(f"cannot read zenoh config {config_file!r}: {exc}") from None
    _refuse_placeholder_password(config, config_file)
    config.insert_json5("mode", json.dumps(mode))
    for name, endpoints in (("listen", listen), ("connect", connect)):
        if endpoints:
            try:
                config.insert_json5(f"{name}/endpoints", json.dumps(list(endpoints)))
            except zenoh.ZError:
                raise BusError(
                    f"bad {name} endpoint in {list(endpoints)}: expected "
                    "<protocol>/<address>, e.g. tcp/127.0.0.1:7447"
                ) from None
    if not listen:  # a default peer listens on every interface
        _set_unless_file_set(config, pristine, "listen/endpoints", [], file_keys)
    # Zenoh's defaults of these two are null / per-mode: any value in the file differs.
    _set_unless_file_set(config, pristine, "scouting/multicast/enabled", False, file_keys)
    _set_unless_file_set(
        config,
        pristine,
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        int(wait_before_close_ms) * 1000,  # Zenoh counts it in microseconds
        file_keys,
        "wait_before_close",
    )
    _set_unless_file_set(
        config,
        pristine,
        "transport/shared_memory/enabled",
        shared_memory,
        file_keys,
        "shared_memory",
    )
    if mode == "client":
        _set_unless_file_set(config, pristine, "connect/timeout_ms", connect_timeout_ms, file_keys)
        _set_unless_file_set(config, pristine, "connect/retry", CLIENT_RETRY, file_keys)
    return config


def file_connect_endpoints(config_file: str) -> list[str]:
    """The endpoints a client opened with this Zenoh JSON5 config file connects to; [] if none."""
    try:
        endpoints = _json(zenoh.Config.from_file(config_file), "connect/endpoints")
    except (zenoh.ZError, OSError) as exc:
        raise BusError(f"cannot read zenoh config {config_file!r}: {exc}") from None
    if isinstance(endpoints, dict):  # the per-mode form {router: [...], peer: [...], client: [...]}
        endpoints = endpoints.get("client")
    return [str(e) for e in endpoints or []]


def _matching(publisher: zenoh.Publisher) -> bool:
    status = publisher.matching_status
    return bool(getattr(status, "matching", status))


class _Declared:
    """Something declared on a ZenohBus; the bus holds it (Zenoh undeclares what is dropped)
    until `close()` or the bus closes, so a caller may ignore the returned handle."""

    def __init__(self, bus: ZenohBus, entity: Any):
        self._bus, self._entity = bus, entity
        self._closed = False
        bus._keep(self)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            _undeclare(self._entity)
            self._bus._forget(self)

    def _release(self) -> None:
        """The bus closes: release whatever waits on this entity (it goes with the session)."""
        self._closed = True


class ZenohSubscription(_Declared):
    """A subscriber whose samples a direct callback puts into a `BoundedQueue`.

    Zenoh's channels count messages only (256 frames of up to 64 MiB each is 16 GiB), so the
    callback counts bytes too. It runs on Zenoh's network thread (`indirect=False`): waiting
    there for room is the backpressure a full FifoChannel gives (the link stops reading, the
    publisher's BLOCK put waits); the default indirect callback would queue up to 256 more
    samples in front of it, unbounded in bytes. Pitfall: each sample takes the GIL on the
    network thread, so a training thread that holds it slows delivery (a 2 ms pure-Python loop
    between drains, loaded 2-core box: 800-1,100 chunks of 110 kB/s, FifoChannel 2,500; both
    far above a 10,000 t/s fleet's 200).
    """

    def __init__(self, bus: ZenohBus, key_expr: str, queue: BoundedQueue):
        self._queue = queue
        callback = Callback(self._on_sample, indirect=False)
        super().__init__(bus, bus._call(bus._session.declare_subscriber, key_expr, callback))

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._queue.put((str(sample.key_expr), sample.payload.to_bytes()))

    def try_recv(self) -> tuple[str, bytes] | None:
        return self._queue.try_get()

    def recv(self, timeout_s: float) -> tuple[str, bytes] | None:
        return self._queue.get(timeout_s)

    def close(self) -> None:
        self._queue.close()  # first: a callback waiting for room returns, undeclare can finish
        super().close()

    def _release(self) -> None:
        self._queue.close()
        super()._release()


def _undeclare(entity: Any) -> None:
    try:
        entity.undeclare()
    except zenoh.ZError:
        pass  # already gone with its session


class ZenohAliveWatcher(_Declared):
    """Liveliness tokens under a key expression, kept current by liveliness events."""

    def __init__(
        self, bus: ZenohBus, session: zenoh.Session, key_expr: str, initial_timeout_s: float
    ):
        self.key_expr = key_expr
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._alive: set[str] = set()
        self._seen: set[str] = set()  # keys the subscriber reported (PUT or DELETE)
        self._recheck: set[str] = set()
        """Keys withdrawn and not rechecked yet: `alive()` starts a get for them."""
        self._checking: set[str] | None = None
        """Keys the get in flight rechecks (None: no get in flight)."""
        self._session = session
        self._generation = 0
        deadline = time.monotonic() + initial_timeout_s
        # Only the subscriber's events change the set. Pitfall: a client withdraws a remote
        # token when its link fails (the learner is killed, a partition outlives the lease)
        # only if it learnt it as a declaration, through a history subscriber; a get's replies
        # are never withdrawn, so a key taken from one could stay alive forever. The get is a
        # barrier only: it lists the members now (and, made first, it is never answered empty
        # as a get right after a history subscriber on a client can be), then we wait until
        # the subscriber has reported each of them, so none is untracked when we return.
        # A member that goes between the get and the subscriber is never reported: after the
        # timeout it is left out, rightly. One that comes in between is in the history.
        live = session.liveliness()
        expected = set()
        for reply in live.get(key_expr, timeout=initial_timeout_s):
            sample = reply.ok
            if sample is not None:
                expected.add(str(sample.key_expr))
        # A Python callback (on zenoh's Python callback thread, not its network thread) keeps the
        # set current even if nobody reads it for a while; a channel could fill up or drop.
        super().__init__(bus, live.declare_subscriber(key_expr, self._on_sample, history=True))
        with self._changed:
            while not expected <= self._seen:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        with self._changed:
            self._seen.add(key)
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(key)
                self._recheck.discard(key)
                if self._checking is not None:
                    self._checking.discard(key)
            else:
                # Kept alive until a recheck confirms it (see `alive`): a stale withdrawal must
                # not make a live member leave and come back.
                self._recheck.add(key)
            self._generation += 1
            self._changed.notify_all()

    def alive(self) -> set[str]:
        """The keys alive now; never waits on the network.

        A withdrawal can be stale: after a partition a client that reconnected redeclares its
        token on its new link, and the old link's lease expiring later withdraws the same key,
        leaving a live member out (seen: `actors_alive` 0 while its chunks arrive). So a key
        withdrawn since the last call stays in the set while a liveliness get, started here and
        answered on Zenoh's callback thread (a subscriber callback must not call Zenoh), asks
        for it: a token that answers keeps it, none removes it. One get at a time, so a token
        that keeps coming and going costs one get per RECHECK_TIMEOUT_S at most, and `generation`
        changes when a get ends.
        """
        with self._lock:
            if self._closed:
                return set()
            alive = set(self._alive)
            if not self._recheck or self._checking is not None:
                return alive  # the common case, once per poll: one lock, no Zenoh call
            checking = self._checking = set(self._recheck)
            self._recheck = set()
        answered: set[str] = set()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                answered.add(str(reply.ok.key_expr))

        def on_done() -> None:
            self._settle(checking, answered)

        try:
            self._session.liveliness().get(
                self.key_expr, Callback(on_reply, drop=on_done), timeout=RECHECK_TIMEOUT_S
            )
        except zenoh.ZError:
            on_done()  # the session is closing: what was withdrawn goes
        return alive

    def _settle(self, checking: set[str], answered: set[str]) -> None:
        """A recheck's get ended: keep the withdrawn keys a token answered for, drop the rest."""
        with self._changed:
            if self._checking is not checking:
                return  # already settled
            # Not those declared again meanwhile (PUT took them out of `checking`), nor those
            # withdrawn again meanwhile: a fresh event for the next recheck.
            for key in checking - self._recheck:
                if key in answered:
                    self._alive.add(key)
                else:
                    self._alive.discard(key)
            self._checking = None
            self._generation += 1
            self._changed.notify_all()

    @property
    def generation(self) -> int:
        """Changes with every liveliness event: re-read `alive()` only when it did."""
        return self._generation


class ZenohBus:
    """One Zenoh session behind the `Bus` protocol; open with `ZenohBus.open`."""

    def __init__(self, session: zenoh.Session):
        self._session = session
        self._lock = threading.Lock()
        self._publishers: dict[tuple[str, bool], zenoh.Publisher] = {}
        self._declared: set[_Declared] = set()
        self._closed = False

    @classmethod
    def open(
        cls,
        mode: str,
        listen: Iterable[str] = (),
        connect: Iterable[str] = (),
        config_file: str | None = None,
        wait_before_close_ms: int = 20_000,
        shared_memory: bool = False,
        connect_timeout_ms: int = -1,
    ) -> ZenohBus:
        """A session; a client waits until it reaches `connect` (forever by default)."""
        listen, connect = list(listen), list(connect)
        config = make_config(
            mode,
            listen,
            connect,
            config_file,
            wait_before_close_ms,
            shared_memory,
            connect_timeout_ms,
        )
        # Zenoh's own log (links closing, scouting) only when the user asks with RUST_LOG.
        zenoh.try_init_log_from_env()
        try:
            session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise BusError(
                f"cannot open a zenoh {mode} session (listen={listen}, connect={connect}): {exc}"
            ) from None
        return cls(session)

    def put(self, key: str, payload: bytes) -> None:
        self._put(key, payload, block=True)

    def put_latest(self, key: str, payload: bytes) -> None:
        self._put(key, payload, block=False)

    def has_subscribers(self, key: str) -> bool:
        return _matching(self._publisher(key, block=True))

    def subscribe(
        self,
        key_expr: str,
        capacity: int,
        newest_only: bool = False,
        max_bytes: int = DEFAULT_MAX_BYTES,
    ) -> ZenohSubscription:
        return ZenohSubscription(self, key_expr, BoundedQueue(capacity, max_bytes, newest_only))

    def serve(self, key: str, get_payload: Callable[[], bytes | None]) -> _Declared:
        def on_query(query: zenoh.Query) -> None:
            try:
                payload = get_payload()
                if payload is not None:
                    query.reply(key, payload)
            finally:
                query.drop()  # the final reply: the querier stops waiting now

        return _Declared(
            self, self._call(self._session.declare_queryable, key, on_query, complete=True)
        )

    def query(self, key: str, timeout_s: float) -> bytes | None:
        replies = self._call(self._session.get, key, timeout=timeout_s)
        result = None
        for reply in replies:  # ends after the last reply or at the timeout
            sample = reply.ok
            if result is None and sample is not None:
                result = sample.payload.to_bytes()
        return result

    def declare_alive(self, key: str) -> _Declared:
        return _Declared(self, self._call(self._session.liveliness().declare_token, key))

    def watch_alive(self, key_expr: str, initial_timeout_s: float = 1.0) -> ZenohAliveWatcher:
        self._check_open()
        try:
            return ZenohAliveWatcher(self, self._session, key_expr, initial_timeout_s)
        except zenoh.ZError as exc:
            raise BusError(f"watch_alive({key_expr!r}): {exc}") from None

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._publishers.clear()
            declared, self._declared = list(self._declared), set()
        for entity in declared:
            entity._release()  # undeclared with the session
        self._session.close()

    def _keep(self, entity: _Declared) -> None:
        with self._lock:
            self._declared.add(entity)

    def _forget(self, entity: _Declared) -> None:
        with self._lock:
            self._declared.discard(entity)

    def _put(self, key: str, payload: bytes, block: bool) -> None:
        publisher = self._publisher(key, block)
        try:
            publisher.put(payload)
        except zenoh.ZError as exc:
            raise BusError(f"put on {key!r}: {exc}") from None

    def _publisher(self, key: str, block: bool) -> zenoh.Publisher:
        with self._lock:
            self._check_open()
            publisher = self._publishers.get((key, block))
            if publisher is None:
                congestion = (
                    zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
                )
                publisher = self._call(
                    self._session.declare_publisher, key, congestion_control=congestion
                )
                self._publishers[(key, block)] = publisher
            return publisher

    def _call(self, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        self._check_open()
        try:
            return fn(*args, **kwargs)
        except zenoh.ZError as exc:
            raise BusError(f"{getattr(fn, '__name__', fn)}: {exc}") from None

    def _check_open(self) -> None:
        if self._closed:
            raise BusClosed("this ZenohBus is closed")
