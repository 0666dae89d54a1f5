"""A live run for the macro-benchmarks: the real learner and N actor processes over loopback Zenoh.

The processes are the runtime's own entry points (`learner_main`, `ActorPool` of `actor_main`),
spawned from here with no restarts: a process that dies fails the benchmark. The bench watches
them through the status topic, as `dclpp-dist status` does, and reads their CPU time and memory
from /proc/<pid> (Linux only).

    with LiveRun(cfg, run_dir) as live:
        live.wait_for(lambda r: r.all_up(), timeout_s=START_TIMEOUT_S, what="every process")
        live.pump(10.0)
        rss = read_memory(live.learner["pid"])
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError

START_TIMEOUT_S = 180.0
"""Spawning, importing torch and connecting take 5-10 s on an idle machine; far more when loaded."""
LEARNER_STOP_TIMEOUT_S = 120.0
FRESH_S = 3.0
"""A status message older than this no longer counts as the process being up [s]."""
STATUS_CAPACITY = 256


def free_endpoint() -> str:
    """A TCP endpoint on 127.0.0.1 whose port was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def _exit(signum, _frame) -> None:
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """SIGTERM unwinds like an exception, so that `LiveRun.__exit__` stops the children."""
    signal.signal(signal.SIGTERM, _exit)


class LiveRun:
    """Learner + `cfg.run.actors` actor processes, and a status subscription to watch them."""

    def __init__(self, cfg: Config, run_dir: Path, *, collect_only: bool = False):
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.collect_only = collect_only
        self.endpoint = free_endpoint()
        self.latest: dict[str, dict[str, Any]] = {}
        self.learner_process = None
        self.pool = None
        self.bus = None

    def __enter__(self) -> LiveRun:
        self.start()
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()

    def start(self) -> None:
        from dclpp_dist.runtime.processes import Endpoints, learner_main
        from dclpp_dist.runtime.supervisor import ActorPool
        from dclpp_dist.transport.keys import Keys
        from dclpp_dist.transport.zenoh_bus import ZenohBus

        ctx = mp.get_context("spawn")  # a Zenoh session must never be inherited through fork
        self.learner_process = ctx.Process(
            target=learner_main,
            args=(self.cfg.to_dict(), str(self.run_dir), Endpoints(listen=(self.endpoint,))),
            kwargs={
                "collect_only": self.collect_only,
                "log_level": "WARNING",
                "progress_every_s": 1e9,
            },
            name="dclpp-bench-learner",
        )
        self.learner_process.start()
        self.pool = ActorPool(
            self.cfg, Endpoints(connect=(self.endpoint,)), list(range(self.cfg.run.actors))
        )
        self.pool.start()
        self.bus = ZenohBus.open(
            "client", connect=[self.endpoint], connect_timeout_ms=int(START_TIMEOUT_S * 1000)
        )
        self._status = self.bus.subscribe(
            Keys(self.cfg.run.run_id).status_all(), capacity=STATUS_CAPACITY, newest_only=True
        )

    def check_alive(self) -> None:
        """A UserError when the learner or an actor has exited."""
        p = self.learner_process
        if p is not None and not p.is_alive():
            raise UserError(f"the learner process exited (code {p.exitcode}); see its log above")
        for slot in self.pool.slots.values() if self.pool else ():
            if slot.process is not None and not slot.process.is_alive():
                raise UserError(
                    f"actor {slot.actor_id} exited (code {slot.process.exitcode}); "
                    f"see its log above"
                )

    def pump(self, seconds: float) -> None:
        """Keep the newest status of every process for `seconds`; fails if a process died."""
        from dclpp_dist.runtime.status import decode_status

        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            item = self._status.recv(min(0.2, left))
            if item is not None:
                msg = decode_status(item[1])
                if msg is not None:
                    self.latest[item[0]] = msg
            self.check_alive()

    def wait_for(self, predicate: Callable[[LiveRun], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate(self):
            if time.monotonic() > deadline:
                raise UserError(f"timed out after {timeout_s:.0f} s waiting for {what}")
            self.pump(0.2)

    @property
    def learner(self) -> dict[str, Any] | None:
        found = [m for m in self.latest.values() if m["role"] == "learner"]
        return found[0] if found else None

    def actors(self, fresh_s: float = FRESH_S) -> list[dict[str, Any]]:
        now = time.time()
        return sorted(
            (m for m in self.latest.values() if m["role"] == "actor" and now - m["time"] < fresh_s),
            key=lambda m: m["id"],
        )

    def all_up(self) -> bool:
        """The learner and every actor published recently, and every actor has stepped."""
        actors = self.actors()
        return (
            self.learner is not None
            and time.time() - self.learner["time"] < FRESH_S
            and len(actors) == self.cfg.run.actors
            and all(a["env_steps"] > 0 for a in actors)
        )

    def stop(self) -> None:
        """The learner first (SIGTERM: final checkpoint), then the actors; nothing left behind."""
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
        if self.pool is not None:
            self.pool.stop()


def _kb_fields(path: Path, names: tuple[str, ...]) -> dict[str, int]:
    out = {}
    for line in path.read_text().splitlines():
        key, _, rest = line.partition(":")
        if key in names:
            out[key] = int(rest.split()[0])
    return out


def read_memory(pid: int, mapped_under: Path | None = None) -> dict[str, int]:
    """VmRSS and its parts [kB] from /proc/<pid>/status; with `mapped_under`, also the resident
    kB of the file mappings below that directory (from /proc/<pid>/smaps)."""
    f = _kb_fields(
        Path(f"/proc/{pid}/status"), ("VmRSS", "RssAnon", "RssFile", "RssShmem", "VmHWM")
    )
    out = {
        "rss_kb": f.get("VmRSS", 0),
        "rss_anon_kb": f.get("RssAnon", 0),
        "rss_file_kb": f.get("RssFile", 0),
        "rss_shmem_kb": f.get("RssShmem", 0),
        "peak_rss_kb": f.get("VmHWM", 0),
    }
    if mapped_under is not None:
        prefix = str(Path(mapped_under).absolute())
        resident = 0
        inside = False
        with open(f"/proc/{pid}/smaps") as smaps:
            for line in smaps:
                head = line.split(maxsplit=5)
                if head and not head[0].endswith(":"):  # a mapping's header line
                    inside = len(head) == 6 and head[5].strip().startswith(prefix)
                elif inside and head[0] == "Rss:":
                    resident += int(head[1])
        out["mapped_resident_kb"] = resident
    return out


def read_cpu_s(pid: int) -> float:
    """User + system CPU seconds used so far by process `pid`."""
    text = Path(f"/proc/{pid}/stat").read_text()
    fields = text[text.rindex(")") + 2 :].split()  # the name in parentheses may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def transition_bytes(variant: str) -> int:
    """Bytes one stored transition takes in the replay storage (every leaf of one row)."""
    from dclpp_dist.benchmarks.learner import synthetic_transitions

    row = synthetic_transitions(1, variant)
    return int(sum(t.element_size() * t.numel() for t in row.values(True, True)))
