"""Checkpoint and replay saved and restored as one crash-consistent unit.

    path = save_snapshot(run_dir, env_steps, payload, rb)   # rows durable, then the checkpoint
    path, data = load_snapshot(run_dir, rb, variant)        # newest checkpoint that loads, and
                                                            # exactly the rows it vouches for

The checkpoint file (atomic) records the replay's `RingState`; it is written only after the
rows it names are durable, so a crash anywhere leaves the newest checkpoint true of the files.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import torch
from torchrl.data import ReplayBuffer

from dclpp_dist.atomic import write_atomic
from dclpp_dist.learning.checkpoint import newest_good_checkpoint, save_checkpoint
from dclpp_dist.learning.replay_ring import RingState
from dclpp_dist.learning.replay_store import (
    ReplayDamaged,
    persist_replay,
    restore_replay,
    start_empty_after,
)

log = logging.getLogger("dclpp.resume")

REPLAY_DIR = "replay"
REPLAY_KEY = "replay"
"""The checkpoint's RingState of the replay under `<run_dir>/replay`."""


def save_snapshot(run_dir: Path, env_steps: int, payload: dict[str, Any], rb: ReplayBuffer) -> Path:
    """Make the replay's rows durable, then write the checkpoint that records their state."""
    state = persist_replay(rb, Path(run_dir) / REPLAY_DIR)
    return save_checkpoint(run_dir, env_steps, {**payload, REPLAY_KEY: state.to_dict()})


def load_snapshot(
    run_dir: Path, rb: ReplayBuffer, expected_variant: str | None
) -> tuple[Path, dict[str, Any]]:
    """The newest checkpoint that loads (one warning when newer ones do not), with its replay
    rows restored into `rb` (a fresh buffer); the replay starts empty, with one warning, when
    its files cannot vouch for it. UserError when no checkpoint loads."""
    path, data, skipped = newest_good_checkpoint(run_dir, expected_variant)
    if skipped:
        log.warning("resuming from %s: %s", path.name, "; ".join(skipped))
    replay_dir = Path(run_dir) / REPLAY_DIR
    record = data.get(REPLAY_KEY)
    if record is None:
        _load_legacy(rb, replay_dir)
        return path, data
    try:
        state = RingState.from_dict(record)
    except ValueError as exc:
        log.warning("%s: %s: resuming with an empty replay buffer", path.name, exc)
        start_empty_after(rb, replay_dir, None)
        return path, data
    try:
        now, compacted = restore_replay(rb, replay_dir, state)
    except ReplayDamaged as exc:
        log.warning("replay of %s: %s: resuming with an empty replay buffer", path.name, exc)
        start_empty_after(rb, replay_dir, state)
        return path, data
    if compacted:
        # The survivors moved: the checkpoint must describe the files as they are now.
        data = {**data, REPLAY_KEY: now.to_dict()}
        write_atomic(path, lambda f: torch.save(data, f))
    dropped = state.size - now.size
    if dropped:
        log.info(
            "replay: %d rows of %s were overwritten after it and are dropped", dropped, path.name
        )
    return path, data


def _load_legacy(rb: ReplayBuffer, replay_dir: Path) -> None:
    """A checkpoint from before RingStates: TorchRL's own metadata, whatever it holds."""
    from dclpp_dist.learning.replay import load_legacy_replay

    try:
        load_legacy_replay(rb, replay_dir)
        writer, capacity = rb._writer, int(rb._storage.max_size)
        if writer._write_count % capacity != writer._cursor:
            # RingStates name rows by write count: make it agree with where the rows are.
            writer._write_count = writer._cursor + (capacity if len(rb) == capacity else 0)
    except FileNotFoundError:
        log.warning("no replay snapshot in %s: resuming with an empty replay buffer", replay_dir)
    except Exception as exc:  # a truncated JSON, a half-written memmap
        log.warning(
            "replay in %s is unreadable (%s): resuming with an empty replay buffer",
            replay_dir,
            type(exc).__name__,
        )
        start_empty_after(rb, replay_dir, None)
