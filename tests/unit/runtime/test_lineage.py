"""Learner epochs from the run directory, not the clock (issue 27 item 1)."""

from __future__ import annotations

import json

from dclpp_dist.runtime import lineage
from dclpp_dist.runtime.lineage import EPOCH_FILE, next_epoch, read_epoch, take_epoch


def test_next_epoch_is_one_above_what_the_run_directory_knows_whatever_the_clock():
    assert next_epoch(None, None, now_ms=1_700_000_000_000) == 1_700_000_000_000  # fresh run
    assert next_epoch(41, None, now_ms=5) == 42
    assert next_epoch(None, 41, now_ms=10**15) == 42
    assert next_epoch(50, 41, now_ms=0) == 51  # the file saw an incarnation the checkpoint missed
    assert next_epoch(30, 41, now_ms=0) == 42


def test_an_incarnation_that_died_before_its_checkpoint_is_outranked_on_a_host_behind(
    tmp_path, monkeypatch
):
    """Before: `max(prev + 1, now_ms)` with prev from the newest checkpoint. Incarnation 2
    died before its first checkpoint; incarnation 3 runs on a host whose clock is 1 h behind:
    its epoch came out below incarnation 2's, and the actors refused its weights for good."""
    now = [2_000_000_000_000]
    monkeypatch.setattr(lineage.time, "time_ns", lambda: now[0] * 1_000_000)
    first = take_epoch(tmp_path, None)
    checkpointed = first  # incarnation 1 wrote a checkpoint
    now[0] += 60_000
    second = take_epoch(tmp_path, checkpointed)  # dies before its first checkpoint
    now[0] -= 3_600_000  # another host, behind
    third = take_epoch(tmp_path, checkpointed)
    assert first < second < third
    assert read_epoch(tmp_path) == third
    assert json.loads((tmp_path / EPOCH_FILE).read_text())["epoch"] == third


def test_a_damaged_epoch_file_falls_back_to_the_checkpoint_with_a_warning(tmp_path, caplog):
    (tmp_path / EPOCH_FILE).write_text('{"epoch": 12')  # cut short
    with caplog.at_level("WARNING", logger="dclpp.learner"):
        assert take_epoch(tmp_path, 40) == 41
    assert "damaged" in caplog.text
    (tmp_path / EPOCH_FILE).write_text('{"epoch": true}')
    assert read_epoch(tmp_path) is None
