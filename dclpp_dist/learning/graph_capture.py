"""A SAC update captured once in a CUDA graph and replayed: warm-up, capture ordering, replay.

Why not tensordict's `CudaGraphModule`: it synchronises the host and clones the outputs on every
replay (a host sync per update), copies the inputs leaf by leaf, and gives no hook to quiesce the
replay's prefetch threads before the capture. `GraphedUpdate` copies each batch into a
`StaticBatch` (one transfer), replays with no host sync, and returns the graph's own output
tensors (read them when logging; the next replay overwrites them).

The capture itself is a `GraphCapture` (two methods), so the ordering is testable on a CPU with a
fake one:

    graphed = GraphedUpdate(update_fn, CudaGraphCapture(device), warmup_calls=5, device=device,
                            before_capture=lambda: drain_prefetch(rb))
    metrics = graphed(rb.sample())   # eager x5 (side stream), then drain + capture, then replays
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase

from dclpp_dist.learning.static_batch import StaticBatch

GRAPH_WARMUP_CALLS = 5
"""Eager calls before the capture (as TorchRL's SOTA SAC: lazy optimiser state, compile, cuBLAS)."""


class CapturedGraph(Protocol):
    outputs: Any
    """The tensors the captured function returned; each replay rewrites them in place."""

    def replay(self) -> None:
        """Run the captured work once more, on the current stream, reading the same inputs."""


class GraphCapture(Protocol):
    """How `GraphedUpdate` warms a function up and records it.

    capture = CudaGraphCapture(torch.device("cuda", 0))
    out = capture.warm_up(fn)          # runs fn() for real
    graph = capture.capture(fn)        # records fn() WITHOUT running it
    graph.replay()                     # runs it; graph.outputs hold the results
    """

    def warm_up(self, fn: Callable[[], Any]) -> Any:
        """Run `fn()` once as preparation for the capture; return its outputs."""

    def capture(self, fn: Callable[[], Any]) -> CapturedGraph:
        """Record `fn()`; its effects happen only on `replay()`."""


class _CudaGraph:
    def __init__(self, graph: torch.cuda.CUDAGraph, outputs: Any) -> None:
        self.graph, self.outputs = graph, outputs

    def replay(self) -> None:
        self.graph.replay()


class CudaGraphCapture:
    """`torch.cuda.graph` capture; warm-up calls run on a side stream, as capture requires."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self._stream = torch.cuda.Stream(device)

    def warm_up(self, fn: Callable[[], Any]) -> Any:
        current = torch.cuda.current_stream(self.device)
        self._stream.wait_stream(current)
        with torch.cuda.stream(self._stream):
            out = fn()
        current.wait_stream(self._stream)
        return out

    def capture(self, fn: Callable[[], Any]) -> CapturedGraph:
        torch.cuda.synchronize(self.device)  # once: nothing of the warm-up may still run
        graph = torch.cuda.CUDAGraph()
        # thread_local: another thread's legal CUDA call (e.g. a pinned allocation) must not
        # invalidate this capture; our own replay prefetch is drained before it anyway.
        with torch.cuda.graph(graph, capture_error_mode="thread_local"):
            outputs = fn()
        return _CudaGraph(graph, outputs)


class GraphedUpdate:
    """`fn(static_batch)`: eager for `warmup_calls` calls, then captured once, then replayed.

    Every call first copies its batch into the static inputs. `before_capture()` runs right
    before the capture, with no sample in flight afterwards (the replay drains its prefetch).
    """

    def __init__(
        self,
        fn: Callable[[TensorDictBase], TensorDictBase],
        capture: GraphCapture,
        warmup_calls: int,
        device: str | torch.device,
        before_capture: Callable[[], None] = lambda: None,
    ) -> None:
        if warmup_calls < 1:
            raise ValueError(f"warmup_calls must be >= 1, got {warmup_calls}")
        self.fn, self.capture, self.warmup_calls = fn, capture, warmup_calls
        self.device = torch.device(device)
        self.before_capture = before_capture
        self.calls = 0
        self.static: StaticBatch | None = None
        self.graph: CapturedGraph | None = None

    @property
    def captured(self) -> bool:
        return self.graph is not None

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        if self.static is None:
            self.static = StaticBatch(batch, self.device)
        static = self.static
        static.copy_(batch)
        if self.calls < self.warmup_calls:
            out = self.capture.warm_up(lambda: self.fn(static.batch))
        else:
            if self.graph is None:
                self.before_capture()
                self.graph = self.capture.capture(lambda: self.fn(static.batch))
            self.graph.replay()
            out = self.graph.outputs
        self.calls += 1
        return out
