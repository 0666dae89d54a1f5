"""Replay insert rate: one `extend` per 50-row chunk vs one per 64 chunks (torch.cat first).

    MPLBACKEND=Agg python launch/microbench/replay_extend.py

Why the learner node inserts each poll's chunks together: TorchRL's `extend` has a fixed cost
per call. Prints transitions/s for both ways, twice each (the box's load drifts).
"""

import tempfile
import time
from pathlib import Path

import torch

from dclpp_dist.benchmarks.learner import synthetic_transitions
from dclpp_dist.config import load_config
from dclpp_dist.runtime import wiring

CHUNKS, ROWS, ROUNDS = 64, 50, 20

torch.set_num_threads(1)
cfg = load_config([], ["replay.capacity=200000"]).checked()
chunks = [synthetic_transitions(ROWS, "b0", seed=i) for i in range(CHUNKS)]
for mode in ("per chunk", "per 64 chunks", "per chunk", "per 64 chunks"):
    with tempfile.TemporaryDirectory() as d:
        rb = wiring.make_replay(cfg, Path(d))
        rb.extend(chunks[0])  # storage laid out before timing
        start = time.perf_counter()
        for _ in range(ROUNDS):
            if mode == "per chunk":
                for c in chunks:
                    rb.extend(c)
            else:
                rb.extend(torch.cat(chunks))
        seconds = time.perf_counter() - start
        print(f"one extend {mode}: {ROUNDS * CHUNKS * ROWS / seconds:,.0f} transitions/s")
