"""A fleet run: the real learner and N synthetic actors in K processes, watched from outside.

The learner is the runtime's own `learner_main` (spawned, listening on `listen`); the synthetic
actors are `synthetic_actor.fleet_process_main` processes. An observer client subscribes to the
status topic (as `dclpp-dist status` does) and to the weights topic, to time each weights
version's publication. Nothing is restarted: a process that dies unasked fails the run.

    with FleetRun(cfg, run_dir, n_actors=16, processes=4, rate_steps_per_s=100) as fleet:
        fleet.start_fleet()
        fleet.wait_for(lambda f: f.learner_alive_count() == 16, 60, "16 actors alive")
        fleet.pump(10.0)
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError

START_TIMEOUT_S = 180.0
"""Spawning and importing torch take 5-10 s idle, far more on a loaded box."""
STOP_TIMEOUT_S = 60.0
LEARNER_STOP_TIMEOUT_S = 120.0


def connect_endpoint(listen: str) -> str:
    """Where a local client connects to reach a learner listening on `listen`."""
    proto, _, address = listen.partition("/")
    host, _, port = address.rpartition(":")
    if host.strip("[]") in ("0.0.0.0", "::", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port}"


def split_ids(n_actors: int, processes: int) -> list[list[int]]:
    """Actor ids 0..n-1 dealt into `processes` nearly equal contiguous groups (none empty)."""
    k = max(1, min(processes, n_actors))
    base, extra = divmod(n_actors, k)
    out, start = [], 0
    for i in range(k):
        size = base + (1 if i < extra else 0)
        out.append(list(range(start, start + size)))
        start += size
    return out


def pin(pid: int, cpus: set[int] | None) -> None:
    """Restrict every thread of process `pid` to `cpus` (None: leave it as it is)."""
    if cpus is None:
        return
    try:
        tids = [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except FileNotFoundError:
        return  # already gone: the caller's liveness checks report it
    for tid in tids:
        try:
            os.sched_setaffinity(tid, cpus)
        except (ProcessLookupError, FileNotFoundError):
            pass


class FleetRun:
    """Learner + synthetic fleet + observer; a context manager that leaves nothing behind."""

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        *,
        n_actors: int,
        processes: int,
        rate_steps_per_s: float,
        listen: str,
        secret: bytes | None = None,
        learner_cpus: set[int] | None = None,
        fleet_cpus: set[int] | None = None,
    ):
        self.cfg = cfg
        self.learner_cpus, self.fleet_cpus = learner_cpus, fleet_cpus
        self.run_dir = Path(run_dir)
        self.n_actors = n_actors
        self.groups = split_ids(n_actors, processes)
        self.rate_steps_per_s = rate_steps_per_s
        self.listen = listen
        self.connect = connect_endpoint(listen)
        self.secret = secret
        self._weights_check = None
        if secret:
            from dclpp_dist.transport.auth import Credentials
            from dclpp_dist.transport.keys import Keys

            keys = Keys(cfg.run.run_id)
            self._weights_check = Credentials(secret=secret).learner_check(
                keys.run_id, keys.weights()
            )
        self.ctx = mp.get_context("spawn")  # a Zenoh session must never be inherited via fork
        self.learner_process = None
        self.fleet_processes: list = []
        self.killed: set[int] = set()
        self.fleet_stopped = False
        self.bus = None
        self.latest: dict[str, dict[str, Any]] = {}
        self.learner_history: list[dict[str, Any]] = []
        self.weights_seen: dict[int, float] = {}
        """Weights version -> wall time the observer first received it."""
        self.weights_bytes: int = 0
        self.go_time: float | None = None

    def __enter__(self) -> FleetRun:
        self.start_learner()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()

    # ---- start -------------------------------------------------------------------------------

    def start_learner(self) -> None:
        from dclpp_dist.runtime.processes import Endpoints, learner_main
        from dclpp_dist.transport.keys import Keys
        from dclpp_dist.transport.zenoh_bus import ZenohBus

        self.learner_process = self.ctx.Process(
            target=learner_main,
            args=(self.cfg.to_dict(), str(self.run_dir), Endpoints(listen=(self.listen,))),
            kwargs={"secret": self.secret, "log_level": "WARNING", "progress_every_s": 1e9},
            name="dclpp-fleet-learner",
        )
        self.learner_process.start()
        pin(self.learner_process.pid, self.learner_cpus)
        self.bus = ZenohBus.open(
            "client", connect=[self.connect], connect_timeout_ms=int(START_TIMEOUT_S * 1000)
        )
        keys = Keys(self.cfg.run.run_id)
        self._status = self.bus.subscribe(
            keys.status_all(), capacity=4 * self.n_actors + 64, newest_only=True
        )
        self._weights = self.bus.subscribe(keys.weights(), capacity=4, newest_only=True)
        self.wait_for(lambda f: f.learner is not None, START_TIMEOUT_S, "the learner's status")

    def start_fleet(self) -> None:
        """Spawn the fleet processes, wait for their imports, then let them all join at once."""
        from dclpp_dist.benchmarks.synthetic_actor import fleet_process_main

        self.ready = [self.ctx.Event() for _ in self.groups]
        self.go, self.hold = self.ctx.Event(), self.ctx.Event()
        self.holding = [self.ctx.Event() for _ in self.groups]
        self.sent = [self.ctx.Array("q", len(g), lock=False) for g in self.groups]
        for i, ids in enumerate(self.groups):
            p = self.ctx.Process(
                target=fleet_process_main,
                args=(
                    self.cfg.to_dict(),
                    i,
                    ids,
                    self.connect,
                    self.rate_steps_per_s,
                    self.secret,
                    self.ready[i],
                    self.go,
                    self.hold,
                    self.holding[i],
                    self.sent[i],
                    str(self.result_path(i)),
                ),
                name=f"dclpp-fleet-{i}",
            )
            p.start()
            pin(p.pid, self.fleet_cpus)
            self.fleet_processes.append(p)
        deadline = time.monotonic() + START_TIMEOUT_S
        for i, event in enumerate(self.ready):
            while not event.wait(0.2):
                self.pump(0.0)
                if time.monotonic() > deadline:
                    raise UserError(f"fleet process {i} not ready after {START_TIMEOUT_S:.0f} s")
        # Again: threads started during the imports (torch, Zenoh) kept the old mask.
        pin(self.learner_process.pid, self.learner_cpus)
        for p in self.fleet_processes:
            pin(p.pid, self.fleet_cpus)
        self.go_time = time.monotonic()
        self.go.set()

    def result_path(self, index: int) -> Path:
        return self.run_dir.parent / f"fleet-{index}.json"

    # ---- watch -------------------------------------------------------------------------------

    def check_alive(self) -> None:
        p = self.learner_process
        if p is not None and not p.is_alive():
            raise UserError(f"the learner process exited (code {p.exitcode}); see its log above")
        for i, q in enumerate(self.fleet_processes):
            if i not in self.killed and not self.fleet_stopped and not q.is_alive():
                raise UserError(f"fleet process {i} exited (code {q.exitcode}); see its log")

    def pump(self, seconds: float) -> None:
        """Keep the newest status of every process and time new weights for `seconds`."""
        from dclpp_dist.runtime.status import decode_status
        from dclpp_dist.transport.messages import decode_weights

        deadline = time.monotonic() + seconds
        while True:
            while (item := self._weights.try_recv()) is not None:
                now = time.time()
                try:
                    version = decode_weights(item[1], check=self._weights_check).version
                except Exception:  # a bad frame is the actors' business, not the observer's
                    continue
                self.weights_seen.setdefault(version, now)
                self.weights_bytes = len(item[1])
            item = self._status.recv(min(0.05, max(deadline - time.monotonic(), 0.0)))
            while item is not None:
                msg = decode_status(item[1])
                if msg is not None:
                    if msg["role"] == "learner" and (
                        self.learner is None or msg["time"] != self.learner["time"]
                    ):
                        self.learner_history.append(msg)
                    self.latest[item[0]] = msg
                item = self._status.try_recv()
            self.check_alive()
            if time.monotonic() >= deadline:
                break

    def wait_for(self, predicate: Callable[[FleetRun], bool], timeout_s: float, what: str) -> float:
        """Seconds waited until `predicate`; UserError after `timeout_s`."""
        start = time.monotonic()
        while not predicate(self):
            if time.monotonic() - start > timeout_s:
                raise UserError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.pump(0.05)
        return time.monotonic() - start

    @property
    def learner(self) -> dict[str, Any] | None:
        found = [m for m in self.latest.values() if m["role"] == "learner"]
        return found[0] if found else None

    def actors(self) -> dict[int, dict[str, Any]]:
        return {m["id"]: m for m in self.latest.values() if m["role"] == "actor"}

    def sent_total(self, groups: list[int] | None = None) -> int:
        """Transitions sent so far by the fleet processes `groups` (default all), exactly."""
        idx = range(len(self.groups)) if groups is None else groups
        return int(sum(sum(self.sent[i]) for i in idx))

    # ---- act ---------------------------------------------------------------------------------

    def set_hold(self, held: bool, timeout_s: float = 30.0) -> None:
        """Stop (or resume) sending in every fleet process; sessions stay open. Holding returns
        once every live process ran a whole round held: `sent_total()` is final then."""
        (self.hold.set if held else self.hold.clear)()
        live = [i for i in range(len(self.groups)) if i not in self.killed]
        self.wait_for(
            lambda f: all(f.holding[i].is_set() == held for i in live),
            timeout_s,
            "the fleet to " + ("hold" if held else "resume"),
        )

    def kill_group(self, index: int) -> int:
        """SIGKILL fleet process `index`; returns how many actors it held."""
        p = self.fleet_processes[index]
        self.killed.add(index)
        os.kill(p.pid, signal.SIGKILL)
        p.join(10)
        return len(self.groups[index])

    def stop_fleet(self) -> dict[str, Any]:
        """SIGTERM the fleet processes; their results merged (killed processes have none)."""
        results: dict[str, Any] = {}
        self.fleet_stopped = True
        for p in self.fleet_processes:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        for i, p in enumerate(self.fleet_processes):
            p.join(STOP_TIMEOUT_S)
            if p.is_alive():
                p.kill()
                p.join(5)
            path = self.result_path(i)
            if i not in self.killed and path.exists():
                results.update(json.loads(path.read_text())["actors"])
        return results

    def stop(self) -> None:
        """Fleet, observer, then the learner (SIGTERM: final checkpoint); nothing left behind."""
        for p in self.fleet_processes:
            if p.is_alive():
                p.kill()
                p.join(5)
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        p = self.learner_process
        if p is not None and p.is_alive():
            os.kill(p.pid, signal.SIGTERM)
            p.join(LEARNER_STOP_TIMEOUT_S)
            if p.is_alive():
                p.kill()
                p.join(5)
