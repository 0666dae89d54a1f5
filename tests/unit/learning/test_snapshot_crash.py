"""Checkpoint and replay are one crash-consistent unit: a SIGKILL at each point of the save
sequence resumes from a checkpoint with exactly rows it held, none written after it."""

import subprocess
import sys

import pytest

from dclpp_dist.learning.checkpoint import checkpoint_steps
from dclpp_dist.learning.snapshot import load_snapshot
from tests.replay_crash_helper import make, rows

# (point, device storage) -> (checkpoint resumed, write counts of the rows restored).
# A memmap replay's inserts reach the files at once, past a fence one row of slack ahead;
# a device replay's reach them only when the second save copies them.
EXPECTED = {
    ("inserted", False): (1, range(18, 25)),
    ("rows_flushed", False): (1, range(18, 25)),
    ("fence_written", False): (1, range(17, 25)),
    ("checkpoint_unrenamed", False): (1, range(17, 25)),
    ("checkpoint_renamed", False): (2, range(17, 37)),
    ("inserted", True): (1, range(5, 25)),
    ("rows_flushed", True): (1, range(17, 25)),
    ("fence_written", True): (1, range(17, 25)),
    ("checkpoint_unrenamed", True): (1, range(17, 25)),
    ("checkpoint_renamed", True): (2, range(17, 37)),
}


def held(rb):
    data = rb[: len(rb)] if len(rb) else None
    if data is None:
        return []
    assert (data["check"] == 3 * data["w"]).all(), "a torn or foreign row"
    return sorted(data["w"].tolist())


@pytest.mark.parametrize(
    "point,device", list(EXPECTED), ids=[f"{p}-{'device' if d else 'memmap'}" for p, d in EXPECTED]
)
def test_sigkill_during_the_save_resumes_with_exactly_the_rows_of_a_checkpoint(
    tmp_path, point, device
):
    r = subprocess.run(
        [sys.executable, "-m", "tests.replay_crash_helper", str(tmp_path), point, str(int(device))],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == -9, r.stderr
    step, expected = EXPECTED[point, device]

    rb = make(tmp_path, device)
    path, _ = load_snapshot(tmp_path, rb, None)
    assert checkpoint_steps(path) == step
    assert held(rb) == list(expected)

    # 4 rows written after the resume, then a second crash before any checkpoint: the same
    # rows again, less the at most 4 + 1 (the fence's slack) those writes may have replaced.
    rb.extend(rows(100, 104))
    again = make(tmp_path, device)
    path2, _ = load_snapshot(tmp_path, again, None)
    assert path2 == path
    assert set(held(again)) <= set(expected) and len(held(again)) >= len(expected) - 5
    again.extend(rows(200, 230))  # a full lap: the restored ring works as a ring
    assert held(again) == list(range(210, 230))
