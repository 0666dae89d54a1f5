"""A learner's save sequence that SIGKILLs itself at one point (tests/unit/learning/test_snapshot_crash.py).

    python -m tests.replay_crash_helper RUN_DIR POINT DEVICE_STORAGE

Capacity 20: rows 0..24 (wrapped), checkpoint 1; rows 25..36, checkpoint 2, dying at POINT of
the second save. Row `w` holds w and 3w, so a torn or foreign row shows.
"""

import os
import signal
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

from dclpp_dist import atomic
from dclpp_dist.config import ReplayConfig
from dclpp_dist.learning import replay_store, snapshot
from dclpp_dist.learning.replay import make_replay

CAPACITY = 20
PAYLOAD = {"variant": "b0", "config": {}, "learner": {}}
POINTS = ("inserted", "rows_flushed", "fence_written", "checkpoint_unrenamed", "checkpoint_renamed")


def rows(first: int, end: int) -> TensorDict:
    w = torch.arange(first, end)
    return TensorDict({"w": w, "check": 3 * w}, [end - first])


def make(run_dir: Path, device_storage: bool):
    cfg = ReplayConfig(capacity=CAPACITY, prefetch_batches=0, device_storage=device_storage)
    return make_replay(cfg, run_dir / snapshot.REPLAY_DIR, batch_size=4)


def die() -> None:
    os.kill(os.getpid(), signal.SIGKILL)


def main(run_dir: Path, point: str, device_storage: bool) -> None:
    rb = make(run_dir, device_storage)
    rb.extend(rows(0, 25))
    snapshot.save_snapshot(run_dir, 1, PAYLOAD, rb)
    rb.extend(rows(25, 37))
    if point == "inserted":
        die()

    fsync_tree, write_fence, replace = (
        replay_store._fsync_tree,
        replay_store.write_fence,
        atomic.os.replace,
    )

    def fsync_then_die(root):
        fsync_tree(root)
        if point == "rows_flushed":
            die()

    def fence_then_die(directory, fence):
        write_fence(directory, fence)
        if point == "fence_written":
            die()

    def replace_or_die(src, dst):
        if point == "checkpoint_unrenamed" and str(dst).endswith(".pt"):
            die()
        replace(src, dst)

    replay_store._fsync_tree = fsync_then_die
    replay_store.write_fence = fence_then_die
    atomic.os.replace = replace_or_die
    snapshot.save_snapshot(run_dir, 2, PAYLOAD, rb)
    if point == "checkpoint_renamed":
        die()


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2], sys.argv[3] == "1")
