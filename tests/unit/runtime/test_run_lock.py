"""One learner per run directory (issue 27 item 1): the lock, its holder, and a crash."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from dclpp_dist.runtime.run_lock import (
    RunDirLocked,
    check_run_dir_free,
    lock_holder,
    lock_run_dir,
)

HOLD = """
import sys, time
from dclpp_dist.runtime.run_lock import lock_run_dir
lock = lock_run_dir(sys.argv[1])
print("locked", flush=True)
time.sleep(120)
"""


def hold_in_child(run_dir):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(run_dir)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_lock_names_the_holder_and_a_released_one_is_free(tmp_path):
    with lock_run_dir(tmp_path / "run"):
        with pytest.raises(RunDirLocked, match=rf"pid {os.getpid()} on host \S+ \(since "):
            lock_run_dir(tmp_path / "run")
        with pytest.raises(RunDirLocked):
            check_run_dir_free(tmp_path / "run")
    check_run_dir_free(tmp_path / "run")
    lock_run_dir(tmp_path / "run").release()


def test_lock_holder_names_a_live_learner_and_only_looks(tmp_path):
    assert lock_holder(tmp_path / "never") is None  # no lock file at all
    proc = hold_in_child(tmp_path)
    try:
        assert lock_holder(tmp_path).startswith(f"pid {proc.pid} on host ")
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert lock_holder(tmp_path) is None  # the lock file stays; no one holds it
    with lock_run_dir(tmp_path):  # and looking left nothing behind that blocks a learner
        assert lock_holder(tmp_path).startswith(f"pid {os.getpid()} ")


def test_a_killed_holder_leaves_no_stale_lock(tmp_path):
    proc = hold_in_child(tmp_path)
    try:
        with pytest.raises(RunDirLocked, match=f"pid {proc.pid} "):
            lock_run_dir(tmp_path)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    lock_run_dir(tmp_path).release()  # the kernel let go with the process


@pytest.mark.parametrize(
    "command",
    [
        ["train", "--serial", "--run-dir"],
        ["learner", "--listen", "tcp/127.0.0.1:0", "--run-dir"],
        ["train", "--listen", "tcp/127.0.0.1:0", "--run-dir"],
    ],
    ids=["train --serial", "learner", "train"],
)
def test_a_second_learner_on_a_run_directory_exits_2_with_one_line(tmp_path, command):
    run = tmp_path / "run"
    run.mkdir()
    proc = hold_in_child(run)
    try:
        started = time.monotonic()
        r = subprocess.run(
            [sys.executable, "-m", "dclpp_dist", *command, str(run)],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert f"is in use by the learner pid {proc.pid} on host" in lines[0]
    assert time.monotonic() - started < 60
