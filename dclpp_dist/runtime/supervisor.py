"""Supervisor: spawns the learner and N local actors, restarts actors that die, stops cleanly.

Processes use the `spawn` start method: a Zenoh session must never be inherited through fork.
On SIGINT/SIGTERM the learner gets SIGTERM first (it writes its final checkpoint), then the
actors; the supervisor exits 0 after a clean stop.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import signal
import socket
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.runtime.identity import EXIT_ID_TAKEN, new_holder
from dclpp_dist.runtime.processes import Endpoints, StopFlag, actor_entry, learner_main

if TYPE_CHECKING:
    from dclpp_dist.transport.auth import Credentials

log = logging.getLogger("dclpp.supervisor")

RESTART_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0)
"""Delay before the k-th consecutive restart of one actor (the last value repeats)."""
STABLE_AFTER_S = 10.0
"""An actor that ran this long before dying restarts without back-off."""
LEARNER_STOP_TIMEOUT_S = 300.0
ACTOR_STOP_TIMEOUT_S = 10.0


def local_connect_endpoint(listen: str) -> str:
    """The endpoint a process on this host uses to reach a learner listening on `listen`."""
    proto, _, address = listen.partition("/")
    host, _, port = address.rpartition(":")
    if host in ("0.0.0.0", "[::]", "::", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def check_listen_endpoint(listen: str) -> None:
    """A UserError unless `listen` is a well-formed endpoint whose TCP port is free here."""
    proto, sep, address = listen.partition("/")
    host, colon, port = address.rpartition(":")
    if (
        not sep
        or not colon
        or not port.isdigit()
        or proto not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")
    ):
        raise UserError(f"--listen {listen!r}: expected PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    if proto != "tcp":
        return
    bind_host = host.strip("[]") or "0.0.0.0"
    family = socket.AF_INET6 if ":" in bind_host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        # As Zenoh does: a port left in TIME_WAIT by a killed learner is free to listen on.
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((bind_host, int(port)))
        except OSError as exc:
            raise UserError(
                f"--listen {listen}: cannot listen there ({exc.strerror}); "
                f"pick another port, e.g. --listen tcp/127.0.0.1:{int(port) + 1}"
            ) from None


SIGTERM_REPEAT_S = 2.0
"""A child asked to stop gets SIGTERM again this often (it ignores signals until it installs
its handlers, see `start_shielded`)."""


def start_shielded(process: mp.Process) -> None:
    """Start `process` with SIGINT and SIGTERM ignored until its entry point installs handlers.

    A terminal's Ctrl-C reaches the whole process group: a child still importing torch would
    die of it (a traceback, or exit code -15) instead of stopping cleanly.
    """
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        process.start()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_process(
    process: mp.Process, timeout_s: float, sig: signal.Signals = signal.SIGTERM
) -> None:
    """`sig` (repeated) until `process` exits, SIGKILL after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while process.is_alive() and time.monotonic() < deadline:
        try:
            os.kill(process.pid, sig)
        except ProcessLookupError:
            break
        process.join(min(SIGTERM_REPEAT_S, max(0.0, deadline - time.monotonic())))
    if process.is_alive():
        process.kill()
        process.join(5)


@dataclass
class ActorSlot:
    actor_id: int | None
    """Explicit id, or None: each process draws its own."""
    index: int = 0
    process: mp.Process | None = None
    started: float = 0.0
    consecutive_failures: int = 0
    restart_at: float | None = None
    restarts: int = 0
    done: bool = False
    """Exited 0 (the run finished, or it was asked to stop): never restarted."""
    refused: bool = False
    """Its explicit id was already alive in the run (exit 2): never restarted."""
    holder: str | None = None
    """The liveliness holder of its current process (`identity.claim_actor_id`)."""

    @property
    def label(self) -> str:
        return str(self.actor_id) if self.actor_id is not None else f"#{self.index} (drawn id)"


@dataclass
class ActorPool:
    """N local actor processes kept alive with back-off restarts."""

    cfg: Config
    endpoints: Endpoints
    actor_ids: list[int | None]
    """One entry per process: an explicit id, or None for an id drawn by the process."""
    secret: bytes | None = None
    credentials: Credentials | None = None
    """The actors' credentials (`transport.auth`); `secret` is the run secret's shorthand."""
    slots: dict[int, ActorSlot] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._ctx = mp.get_context("spawn")
        self._cfg_dict = self.cfg.to_dict()

    @property
    def restarts(self) -> int:
        return sum(s.restarts for s in self.slots.values())

    def _start(self, slot: ActorSlot) -> None:
        # A restart waits out its predecessor's token, which can outlive the process by the
        # lease; any other holder of its id is a refusal.
        predecessor, slot.holder = slot.holder, new_holder()
        slot.process = self._ctx.Process(
            target=actor_entry,
            args=(self._cfg_dict, slot.actor_id, self.endpoints),
            kwargs={
                "secret": self.secret,
                "credentials": self.credentials,
                "holder": slot.holder,
                "predecessor": predecessor,
            },
            name=f"dclpp-actor-{slot.index}",
            daemon=False,
        )
        start_shielded(slot.process)
        slot.started = time.monotonic()
        slot.restart_at = None

    def start(self) -> None:
        for index, actor_id in enumerate(self.actor_ids):
            self.slots[index] = slot = ActorSlot(actor_id, index)
            self._start(slot)

    def check(self) -> None:
        """Restart dead actors after their back-off delay."""
        now = time.monotonic()
        for slot in self.slots.values():
            p = slot.process
            if slot.done:
                continue
            if p is not None and not p.is_alive() and p.exitcode in (0, EXIT_ID_TAKEN):
                slot.done = True
                slot.refused = p.exitcode == EXIT_ID_TAKEN
                if slot.refused:
                    log.warning("actor %s refused its id; the other actors go on", slot.label)
                else:
                    log.info("actor %s exited (the run finished)", slot.label)
                continue
            if p is not None and not p.is_alive() and slot.restart_at is None:
                ran_s = now - slot.started
                slot.consecutive_failures = (
                    1 if ran_s >= STABLE_AFTER_S else (slot.consecutive_failures + 1)
                )
                delay = RESTART_BACKOFF_S[
                    min(slot.consecutive_failures - 1, len(RESTART_BACKOFF_S) - 1)
                ]
                slot.restart_at = now + delay
                log.warning(
                    "actor %s exited with code %s after %.1f s; restarting in %.1f s",
                    slot.label,
                    p.exitcode,
                    ran_s,
                    delay,
                )
            if slot.restart_at is not None and now >= slot.restart_at:
                slot.restarts += 1
                self._start(slot)
                log.info("actor %s restarted (restart #%d)", slot.label, slot.restarts)

    def all_done(self) -> bool:
        return bool(self.slots) and all(s.done for s in self.slots.values())

    def any_refused(self) -> bool:
        return any(s.refused for s in self.slots.values())

    def stop(self, timeout_s: float = ACTOR_STOP_TIMEOUT_S) -> None:
        procs = [s.process for s in self.slots.values() if s.process is not None]
        for p in procs:
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + timeout_s
        for p in procs:
            stop_process(p, max(0.0, deadline - time.monotonic()))


def run_training(
    cfg: Config,
    run_dir: Path,
    listen: str,
    *,
    zenoh_config: str = "",
    resume: bool = False,
    secret: bytes | None = None,
    credentials: Credentials | None = None,
    actor_credentials: Credentials | None = None,
    poll_s: float = 0.2,
) -> int:
    """Learner + `cfg.run.actors` local actors until the run ends or a signal arrives.

    `credentials` are the learner's, `actor_credentials` its local actors' (the same object in
    run-secret mode; key files give each role its own key)."""
    check_listen_endpoint(listen)
    ctx = mp.get_context("spawn")
    learner_endpoints = Endpoints(listen=(listen,), zenoh_config=zenoh_config)
    actor_endpoints = Endpoints(
        connect=(local_connect_endpoint(listen),), zenoh_config=zenoh_config
    )
    stop = StopFlag().install()
    learner = ctx.Process(
        target=learner_main,
        args=(cfg.to_dict(), str(run_dir), learner_endpoints),
        kwargs={
            "resume": resume,
            "secret": secret,
            "credentials": credentials,
            "local_actors": cfg.run.actors,
        },
        name="dclpp-learner",
    )
    pool = ActorPool(
        cfg,
        actor_endpoints,
        list(range(cfg.run.actors)),
        secret=secret,
        credentials=actor_credentials,
    )
    start_shielded(learner)
    pool.start()
    log.info(
        "started learner (pid %d) and %d actors; run dir %s", learner.pid, cfg.run.actors, run_dir
    )
    try:
        while learner.is_alive() and not stop():
            pool.check()
            time.sleep(poll_s)
    finally:
        if learner.is_alive():
            log.info("stopping the learner (final checkpoint)...")
            # The learner is told the user's own signal, so that its last line names it.
            user_signal = signal.Signals[stop.signal_name] if stop() else signal.SIGTERM
            stop_process(learner, LEARNER_STOP_TIMEOUT_S, user_signal)
            if learner.exitcode == -signal.SIGKILL:
                log.error("learner did not stop within %.0f s; killed it", LEARNER_STOP_TIMEOUT_S)
        pool.stop()
    log.info("actors restarted %d times in all", pool.restarts)
    if learner.exitcode not in (0, None):
        log.error("learner exited with code %s", learner.exitcode)
        return 1
    return 0


def run_actors(
    cfg: Config,
    endpoints: Endpoints,
    actor_ids: list[int | None],
    *,
    secret: bytes | None = None,
    credentials: Credentials | None = None,
    poll_s: float = 0.2,
) -> int:
    """N actor processes on this machine, restarted when they die, until a signal arrives or
    every one is done. A refused id (exit 2) ends only its own process; the command then exits
    2 once the others are done too (each refused process printed the one line saying why)."""
    stop = StopFlag().install()
    pool = ActorPool(cfg, endpoints, actor_ids, secret=secret, credentials=credentials)
    pool.start()
    try:
        while not stop() and not pool.all_done():
            pool.check()
            time.sleep(poll_s)
    finally:
        pool.stop()
    if pool.any_refused():
        return EXIT_ID_TAKEN
    if pool.all_done():
        log.info("the run finished: all %d actors exited", len(actor_ids))
    return 0
