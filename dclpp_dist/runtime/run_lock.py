"""One learner per run directory: an exclusive lock on `<run_dir>/learner.lock`, held for the
learner's whole life, whose file names the holder (host, pid, since) for the refusal message.

`flock` is released by the kernel when its process dies, however it dies (SIGKILL, OOM), so a
crash never leaves a stale lock for `--auto-resume` to trip on. Two learners on one run
directory would both ingest, flip the actors' pause flag with each other's control, and write
the same checkpoint names and replay memmap; the second one now exits 2 with one line instead.

Scope: processes that share a kernel, or a filesystem whose locks span hosts (local disks,
NFSv4, Lustre and GPFS with locking on). On NFSv3 without lockd, `flock` may succeed on both
hosts; the learner epoch file (`lineage.py`) and the warning about another learner publishing
in the run are the fallbacks there.
"""

from __future__ import annotations

import datetime
import fcntl
import json
import os
import socket
from pathlib import Path

from dclpp_dist.errors import UserError

LOCK_NAME = "learner.lock"


class RunDirLocked(UserError):
    """Another live learner holds the run directory."""


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text())
        return f"pid {int(info['pid'])} on host {info['host']} (since {info['since']})"
    except (OSError, ValueError, KeyError, TypeError):
        return "another process (its lock file names no holder)"


class RunLock:
    """The held lock; `release()` (or the process's end) frees it."""

    def __init__(self, path: Path, fd: int):
        self.path = path
        self._fd: int | None = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __enter__(self) -> RunLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_run_dir(run_dir: str | Path) -> RunLock:
    """Take the run directory's learner lock, or raise RunDirLocked naming its holder."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise RunDirLocked(
            f"run directory {run_dir} is in use by the learner {_holder(path)}: stop that "
            "learner first, or give this one another --run-dir (or --run-id)"
        ) from None
    except OSError as exc:
        os.close(fd)
        raise UserError(f"cannot lock run directory {run_dir}: {exc.strerror}") from None
    info = {
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "since": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, (json.dumps(info) + "\n").encode(), 0)
    return RunLock(path, fd)


def lock_holder(run_dir: str | Path) -> str | None:
    """Who holds `run_dir`'s learner lock ("pid N on host H (since T)"), or None when no live
    learner does. It only looks: a shared lock is tried and let go at once (as
    `check_run_dir_free` does with the exclusive one), so only a learner started in that same
    instant could be refused, with the usual one-line "in use" message."""
    path = Path(run_dir) / LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None  # no lock file: no learner ever ran here
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return _holder(path)
    except OSError:
        return None  # a filesystem without flock: lock_run_dir refuses it, so no learner runs
    finally:
        os.close(fd)  # closing drops the shared lock if it was taken
    return None


def check_run_dir_free(run_dir: str | Path) -> None:
    """RunDirLocked if a live learner holds `run_dir` (the lock is taken and let go at once):
    for commands that start the learner in a child process and want to refuse up front."""
    if not Path(run_dir).is_dir():
        return
    lock_run_dir(run_dir).release()
