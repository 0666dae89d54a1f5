"""The learner's epoch (weights lineage) of each incarnation, kept in the run directory.

Every incarnation of a run's learner publishes under a new epoch, above every earlier one, so
actors take a resumed learner's weights at once although its version numbers start lower, and
refuse frames of incarnations that are gone. The epoch was `max(prev + 1, wall-clock ms)` with
`prev` from the newest checkpoint: an incarnation that died before its first checkpoint, then
a resume on a host whose clock is behind, made the epoch go down, and actors refused the
resumed learner's weights for good. Now each incarnation writes its epoch to
`<run_dir>/learner_epoch.json` (atomically, under the run-dir lock of `run_lock.py`) before it
publishes anything, and the next one takes `max(file, checkpoint) + 1`: no clock involved.

Only a fresh run directory seeds its first epoch from the clock (milliseconds): a new run that
reuses a run id then starts above the old run's epochs, which its actors may still hold.
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from pathlib import Path

log = logging.getLogger("dclpp.learner")

EPOCH_FILE = "learner_epoch.json"


def read_epoch(run_dir: str | Path) -> int | None:
    """The epoch the last incarnation recorded, or None (no file, or a damaged one)."""
    path = Path(run_dir) / EPOCH_FILE
    try:
        epoch = json.loads(path.read_text())["epoch"]
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, TypeError):
        log.warning("%s is damaged; the epoch is taken from the newest checkpoint", path)
        return None
    if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 0:
        log.warning("%s holds no valid epoch; the epoch is taken from the checkpoint", path)
        return None
    return epoch


def next_epoch(recorded: int | None, checkpoint_epoch: int | None, now_ms: int) -> int:
    """This incarnation's epoch: one above what the run directory knows (the epoch file, the
    newest checkpoint); a fresh run directory (neither) starts at `now_ms`."""
    known = [e for e in (recorded, checkpoint_epoch) if e is not None and e >= 0]
    return max(known) + 1 if known else int(now_ms)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)  # the rename itself survives a power cut
    finally:
        os.close(fd)


def take_epoch(run_dir: str | Path, checkpoint_epoch: int | None) -> int:
    """Choose this incarnation's epoch and record it in the run directory before use (hold the
    run-dir lock: two learners must not take one epoch)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    epoch = next_epoch(read_epoch(run_dir), checkpoint_epoch, time.time_ns() // 1_000_000)
    record = {"epoch": epoch, "host": socket.gethostname(), "pid": os.getpid()}
    _write_atomically(run_dir / EPOCH_FILE, json.dumps(record) + "\n")
    return epoch
