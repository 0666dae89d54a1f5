"""The replay's half of a checkpoint, crash-consistent: durable rows, a write fence, a restore
that trusts only the rows the checkpoint's `RingState` vouches for (see `replay_ring`).

The memmap under `<dir>/storage` is the live ring: rows written after a checkpoint land in it
too, so a checkpoint never describes the files by itself. Instead

    before a row reaches the files:  `<dir>/fence.json` (atomic, fsynced) bounds its write count
    at a checkpoint:                 `persist_replay` fsyncs the rows and returns the RingState
                                     that goes into the (atomic) checkpoint file
    on resume:                       `restore_replay(rb, dir, state)` keeps the rows of `state`
                                     that the fence proves untouched, compacted onto [0, n)

No JSON that TorchRL writes (buffer_metadata.json, ...) is read for a checkpoint that has a
RingState.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, ReplayBuffer, RoundRobinWriter

from dclpp_dist.atomic import write_atomic
from dclpp_dist.learning.replay_ring import (
    RingState,
    compaction_moves,
    next_fence,
    rebased_write_count,
    surviving_rows,
)

FENCE_FILE = "fence.json"
STORAGE_SUBDIR = "storage"
"""The memmap files live in `<dir>/storage` (the scratch dir of a memmap replay)."""


class ReplayDamaged(Exception):
    """The stored replay cannot be trusted (unreadable fence or storage, foreign shape)."""


def read_fence(directory: Path) -> int | None:
    """The durable fence of the replay in `directory`; None when it has none yet."""
    path = Path(directory) / FENCE_FILE
    if not path.is_file():
        return None
    try:
        fence = json.loads(path.read_text(encoding="utf-8"))["write_count_bound"]
    except (ValueError, KeyError, TypeError, OSError) as exc:
        raise ReplayDamaged(f"{path}: unreadable ({type(exc).__name__})") from None
    if not isinstance(fence, int) or fence < 0:
        raise ReplayDamaged(f"{path}: not a write count: {fence!r}")
    return fence


def write_fence(directory: Path, fence: int) -> None:
    """Make `fence` the durable bound (temp file, fsync, rename, fsync of the directory)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    text = json.dumps({"write_count_bound": int(fence)})

    def write(f) -> None:
        f.write(text)

    write_atomic(Path(directory) / FENCE_FILE, write, binary=False)


class FencedWriter(RoundRobinWriter):
    """TorchRL's round-robin writer that raises the durable fence before rows reach the files.

    `fence_inserts`: a memmap replay's inserts write the files at once; a device replay's reach
    them only in `persist_replay`, which raises the fence itself.
    """

    def __init__(self, directory: Path, slack_rows: int, fence_inserts: bool) -> None:
        super().__init__()
        self.directory = Path(directory)
        self.slack_rows = slack_rows
        self.fence_inserts = fence_inserts
        self.fence = 0
        self.persisted_write_count = 0
        """Rows below this write count are in the files (device replay)."""

    def ensure_fence(self, write_count: int, rows: int, slack_rows: int) -> None:
        new = next_fence(self.fence, write_count, rows, slack_rows)
        if new is not None:
            write_fence(self.directory, new)
            self.fence = new

    def add(self, data):
        if self.fence_inserts:
            self.ensure_fence(self._write_count, 1, self.slack_rows)
        return super().add(data)

    def extend(self, data):
        if self.fence_inserts:
            self.ensure_fence(self._write_count, len(data), self.slack_rows)
        return super().extend(data)


def ring_state(rb: ReplayBuffer) -> RingState:
    return RingState(int(rb._writer._write_count), len(rb), int(rb._storage.max_size))


def _fsync_tree(root: Path) -> None:
    """fsync every file under `root` (the memmap's dirty pages included) and the directories."""
    for dirpath, _dirs, files in os.walk(root):
        for name in [*files, "."]:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


def persist_replay(rb: ReplayBuffer, directory: Path) -> RingState:
    """Make the rows of `rb` durable under `directory`; returns the state a checkpoint records.

    Called between inserts (no write in flight), so the fence may drop to the write count.
    """
    directory = Path(directory).absolute()
    writer: FencedWriter = rb._writer
    state = ring_state(rb)
    storage = rb._storage
    if state.size == 0:
        return state
    disk_dir = directory / STORAGE_SUBDIR
    if isinstance(storage, LazyMemmapStorage):
        _fsync_tree(disk_dir)
        if writer.fence != state.write_count:
            write_fence(directory, state.write_count)
            writer.fence = state.write_count
        return state
    # A device replay: copy the rows written since the last persist into the files, in place.
    writer.ensure_fence(state.write_count, 0, 0)
    src = storage._storage
    changed = state.write_count - writer.persisted_write_count
    if not (disk_dir / "meta.json").is_file():
        src.cpu().memmap(disk_dir)
    else:
        disk = TensorDict.load_memmap(disk_dir)
        if changed >= state.capacity:
            disk.update_(src.cpu())
        elif changed > 0:
            index = torch.arange(writer.persisted_write_count, state.write_count) % state.capacity
            disk[index] = src[index.to(src.device)].cpu()
    _fsync_tree(disk_dir)
    writer.persisted_write_count = state.write_count
    return state


def _open_storage(directory: Path, capacity: int) -> TensorDict:
    disk_dir = Path(directory) / STORAGE_SUBDIR
    try:
        disk = TensorDict.load_memmap(disk_dir)
    except Exception as exc:  # tensordict raises many types for missing or truncated metadata
        raise ReplayDamaged(f"{disk_dir}: unreadable ({type(exc).__name__})") from None
    if disk.batch_size[:1] != torch.Size([capacity]):
        raise ReplayDamaged(f"{disk_dir}: holds {disk.batch_size[0]} rows, expected {capacity}")
    return disk


def restore_replay(rb: ReplayBuffer, directory: Path, state: RingState) -> tuple[RingState, bool]:
    """Load the rows of `state` that survived since into `rb` (fresh, from `make_replay`).

    Returns the state now in `rb` and whether it differs from `state` in layout (survivors
    were compacted: the checkpoint must then record the new state). ReplayDamaged when the
    files cannot vouch for any row.
    """
    directory = Path(directory).absolute()
    writer: FencedWriter = rb._writer
    storage = rb._storage
    if state.capacity != storage.max_size:
        raise ReplayDamaged(
            f"replay.capacity is {storage.max_size}, the checkpoint's replay holds {state.capacity}"
        )
    if state.size == 0:
        return state, False
    fence = read_fence(directory)
    if fence is None:
        raise ReplayDamaged(f"{directory / FENCE_FILE}: missing")
    fence = max(fence, state.write_count)
    disk = _open_storage(directory, state.capacity)
    rows = surviving_rows(state, fence)
    movers, holes = compaction_moves(rows, state.capacity)
    n = len(rows)
    if len(movers):
        # Holes hold no survivor: a crash here leaves `state` and the fence still true.
        disk[torch.from_numpy(holes)] = disk[torch.from_numpy(movers)]
        _fsync_tree(directory / STORAGE_SUBDIR)
        now = RingState(rebased_write_count(n, fence, state.capacity), n, state.capacity)
    else:
        now = RingState(rows.stop, n, state.capacity)
    if isinstance(storage, LazyMemmapStorage):
        storage._storage = disk
        storage.initialized = True
    else:
        storage._init(disk[0])
        storage._storage[:n] = disk[:n].to(storage._storage.device)
        writer.persisted_write_count = now.write_count
    storage._len = n
    writer._write_count = now.write_count
    writer._cursor = now.cursor
    writer.fence = max(fence, now.write_count)
    return now, bool(len(movers))


def start_empty_after(rb: ReplayBuffer, directory: Path, state: RingState | None) -> None:
    """Start `rb` (fresh) empty over the untrusted files in `directory`, at a write count that
    leaves no older checkpoint a row to trust; the files are removed."""
    writer: FencedWriter = rb._writer
    capacity = int(rb._storage.max_size)
    seen = state.write_count + state.capacity if state is not None else 0
    write_count = rebased_write_count(0, seen, capacity)
    directory = Path(directory).absolute()
    write_fence(directory, write_count)  # first: a crash below must not revive any row
    shutil.rmtree(directory / STORAGE_SUBDIR, ignore_errors=True)
    # A failed load may have left the storage on the removed files: the next insert makes new.
    rb._storage.initialized = False
    rb._storage._len = 0
    writer.fence = write_count
    writer._write_count = write_count
    writer._cursor = 0
    writer.persisted_write_count = write_count
