"""Replay: a TorchRL ReplayBuffer over LazyMemmapStorage on disk (or LazyTensorStorage on the
learner's device, `replay.device_storage`), its save/restore, and the update-to-data rate
limiter (in the spirit of Reverb's SampleToInsertRatio).

    rb = make_replay(cfg.replay, run_dir / "replay", cfg.sac.batch_size, "cpu")
    rb.extend(transitions)                # TensorDict (T,) with TorchRL keys
    batch = rb.sample()                   # (batch_size,) on the CPU
    drain_prefetch(rb)                    # no sample in flight (before a CUDA graph capture)
    state = persist_replay(rb, run_dir / "replay")   # replay_store: what a checkpoint records
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import torch
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    RandomSampler,
    ReplayBuffer,
)

from dclpp_dist.config import ReplayConfig
from dclpp_dist.learning.replay_store import STORAGE_SUBDIR, FencedWriter

FENCE_SLACK_FRACTION = 1 / 64
"""Rows a fence write covers beyond the insert, as a fraction of the capacity: one durable write
per 1/64 of the ring, and a crash costs at most that many rows more than were overwritten."""


def make_replay(
    cfg: ReplayConfig, scratch_dir: Path, batch_size: int, device: str | torch.device = "cpu"
) -> ReplayBuffer:
    """Uniform replay of `cfg.capacity` transitions memory-mapped under `scratch_dir/storage`.

    Samples are TensorDicts of `batch_size` transitions in pageable CPU memory;
    `cfg.prefetch_batches` threads gather them ahead. They are not pinned here: a CUDA learner
    packs each one into a single pinned buffer and moves it in one transfer (`StaticBatch`), and
    prefetch threads that never call into CUDA cannot disturb a CUDA graph capture.
    With `cfg.device_storage` the transitions live on `device` (the learner's) instead, and so
    do the samples: no host-to-device copy per update, one per inserted chunk.
    """
    device = torch.device(device)
    scratch = Path(scratch_dir).absolute()
    slack_rows = max(1, int(cfg.capacity * FENCE_SLACK_FRACTION))
    writer = FencedWriter(scratch, slack_rows, fence_inserts=not cfg.device_storage)
    if cfg.device_storage:
        storage = LazyTensorStorage(cfg.capacity, device=device)
    else:
        scratch.mkdir(parents=True, exist_ok=True)
        storage = LazyMemmapStorage(
            cfg.capacity, scratch_dir=scratch / STORAGE_SUBDIR, existsok=True
        )
    return ReplayBuffer(
        storage=storage,
        sampler=RandomSampler(),
        writer=writer,
        batch_size=batch_size,
        prefetch=cfg.prefetch_batches or None,
    )


def drain_prefetch(rb: ReplayBuffer) -> None:
    """Wait until no prefetch thread is gathering a sample (nothing new starts until `sample()`)."""
    # TorchRL has no public call for this; its queue holds the futures of samples in flight.
    with rb._futures_lock:
        futures = tuple(getattr(rb, "_prefetch_queue", ()))
    for future in futures:
        future.exception()  # waits; an error surfaces on the `sample()` that pops it


def load_legacy_replay(rb: ReplayBuffer, directory: Path) -> None:
    """Restore a replay that TorchRL's `dumps` wrote (checkpoints without a RingState)."""
    directory = Path(directory).absolute()
    if not (directory / "buffer_metadata.json").is_file():
        raise FileNotFoundError(f"no saved replay buffer in {directory}")
    rb.loads(directory)


@dataclass(frozen=True)
class UTDRateLimiter:
    """Keeps SAC updates within an absolute error buffer of `target_ratio` x inserted transitions.

    As Reverb's `SampleToInsertRatio`: the target is `target_ratio * inserts` updates and the
    band is `error_buffer_updates` either side, whatever the length of the run. The learner
    waits when one more update would exceed `target_ratio * inserts + error_buffer_updates` or
    fewer than `min_inserts` transitions arrived; collection pauses (and the learner stops
    inserting) when the learner lags by more than the buffer. A buffer of at least one update
    means some side may always proceed.
    """

    target_ratio: float
    error_buffer_updates: float
    min_inserts: int

    def __post_init__(self) -> None:
        if not (self.target_ratio > 0 and math.isfinite(self.target_ratio)):
            raise ValueError(f"target_ratio must be a positive number, got {self.target_ratio}")
        if not (self.error_buffer_updates >= 1 and math.isfinite(self.error_buffer_updates)):
            raise ValueError(f"error_buffer_updates must be >= 1, got {self.error_buffer_updates}")
        if self.min_inserts < 0:
            raise ValueError(f"min_inserts must be >= 0, got {self.min_inserts}")

    def lag(self, updates: int, inserts: int) -> float:
        """Updates the learner is behind the target (negative: ahead of it)."""
        return self.target_ratio * inserts - updates

    def learner_may_update(self, updates: int, inserts: int) -> bool:
        """True when the learner may run one more update now."""
        if inserts < max(self.min_inserts, 1):
            return False
        return updates + 1 - self.target_ratio * inserts <= self.error_buffer_updates

    def collection_should_pause(self, updates: int, inserts: int) -> bool:
        """True when no more transitions should come in until the learner catches up."""
        if inserts < max(self.min_inserts, 1):
            return False
        return self.lag(updates, inserts) > self.error_buffer_updates
