"""Ingest of transition frames off the learner's update path.

Decoding, authenticating (HMAC), validating and copying a chunk into tensors is most of what a
received chunk costs (~5 us per transition here). `Inline` does it on the caller's thread when
asked: the learner's default (`transport.ingest_thread: false`), between updates. `IngestThread`
does it on a thread of its own, so the training thread only sequences and inserts ready chunks;
under one GIL that cost more than it saved (likely: the thread takes the GIL each time a torch
op of the training thread releases it, and the training thread then waits for it back). With
the learner on a core of its own and a 10,000 t/s fleet, updates ran at 0.75-0.78 of the learner
alone with the thread and 0.83-0.92 inline (`bench fleet`, docs/performance.md). Both hand out
`Ingested` items in arrival order.

    ingest = IngestThread(subscription, decode_frame_fn)
    while (item := ingest.try_get()) is not None:
        ...   # item.reason set: rejected; else item.chunk and item.td
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

READY_CAPACITY = 64
"""Decoded chunks waiting for the training thread; beyond, the thread waits (backpressure)."""
RECV_TIMEOUT_S = 0.05


@dataclass(frozen=True)
class Ingested:
    """One received frame: a decoded chunk with its tensors, or the reason it was rejected."""

    key: str
    chunk: Any = None
    td: Any = None
    reason: str = ""
    nbytes: int = 0
    """Size of the received frame [bytes]: what decoding it cost."""


class Inline:
    """Decodes on the caller's thread, one frame per `try_get`."""

    def __init__(self, subscription, decode: Callable[[str, bytes], Ingested]):
        self._sub, self._decode = subscription, decode

    def try_get(self) -> Ingested | None:
        item = self._sub.try_recv()
        return None if item is None else self._decode(*item)

    def close(self) -> None:
        pass


class IngestThread:
    """Decodes on a daemon thread into a bounded queue of `Ingested`."""

    def __init__(
        self, subscription, decode: Callable[[str, bytes], Ingested], capacity: int = READY_CAPACITY
    ):
        self._sub, self._decode = subscription, decode
        self._ready: queue.Queue[Ingested] = queue.Queue(maxsize=capacity)
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="dclpp-ingest", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                item = self._sub.recv(RECV_TIMEOUT_S)
                if item is None:
                    continue
                ready = self._decode(*item)
                while not self._stop.is_set():
                    try:
                        self._ready.put(ready, timeout=RECV_TIMEOUT_S)
                        break
                    except queue.Full:
                        continue
        except BaseException as exc:  # surfaced on the training thread by try_get
            self.error = exc

    def try_get(self) -> Ingested | None:
        try:
            return self._ready.get_nowait()
        except queue.Empty:
            if self.error is not None:
                raise RuntimeError("the ingest thread failed") from self.error
            return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
