"""Rejected frames cost the training thread little: a frame too large for any valid chunk is
refused before its seal is hashed, one drain decodes a bounded number of bytes, and a flood of
rejections logs one line per reason per period while the counters count each."""

from __future__ import annotations

import logging

import pytest

from dclpp_dist.runtime import learner_node as ln
from dclpp_dist.runtime.log_limit import WarnEvery
from tests.unit.runtime.test_signed_runtime import KEYS, SECRET, chunk_frame, learner_node

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_a_frame_larger_than_any_valid_chunk_is_refused_before_its_seal_is_checked(tmp_path):
    node, bus = learner_node(tmp_path, SECRET)
    try:
        big = chunk_frame(SECRET, seq=0, epoch=node.epoch, t=2000)  # 50x the longest chunk
        assert len(big) > node.spec.max_frame_bytes()
        bus.put(KEYS.transitions(0), big)
        node.drain()
        # Verified first, it would be a valid seal, then "chunk_length".
        assert dict(node.rejected_by_reason) == {"oversized": 1}
        longest = chunk_frame(SECRET, seq=0, epoch=node.epoch, t=node.spec.max_transitions)
        assert len(longest) <= node.spec.max_frame_bytes()
        bus.put(KEYS.transitions(0), longest)
        node.drain()
        assert node.env_steps == node.spec.max_transitions
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_one_drain_decodes_a_bounded_number_of_bytes(tmp_path):
    node, bus = learner_node(tmp_path, SECRET)
    try:
        n = 2 * ln.DRAIN_BYTES_PER_POLL // 2**20
        for _ in range(n):
            bus.put(KEYS.transitions(0), b"\0" * 2**20)  # 1 MiB that is no frame
        node.drain()
        assert node.messages_rejected == ln.DRAIN_BYTES_PER_POLL // 2**20
        node.drain()
        assert node.messages_rejected == n
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_a_flood_of_rejections_logs_one_line_per_reason_per_period(tmp_path, caplog):
    node, bus = learner_node(tmp_path, SECRET)
    now = [0.0]
    node._warn_rejected = WarnEvery(ln.log, every_s=10.0, clock=lambda: now[0])
    try:
        with caplog.at_level(logging.WARNING, logger="dclpp.learner"):
            for _ in range(50):
                bus.put(KEYS.transitions(0), b"not a frame")
            bus.put("dclpp/utd/transitions/x", b"bad key")
            node.drain()
            lines = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
            assert len(lines) == 2  # one per reason
            assert node.messages_rejected == 51
            assert node.rejected_by_reason == {"truncated": 50, "bad_key": 1}
            caplog.clear()
            now[0] = 11.0
            bus.put(KEYS.transitions(0), b"not a frame")
            node.drain()
            lines = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
            assert len(lines) == 1 and "49 more" in lines[0]
            assert node.status_fields()["messages_rejected"] == 52
    finally:
        node.close(final_checkpoint=False)
        bus.close()


def test_warn_every_logs_each_topic_at_most_once_per_period(caplog):
    now = [0.0]
    warn = WarnEvery(logging.getLogger("t"), every_s=5.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="t"):
        assert warn("a", "x %s", 1) and warn("b", "y")
        assert not warn("a", "x %s", 2) and not warn("a", "x %s", 3)
        now[0] = 5.0
        assert warn("a", "x %s", 4)
    assert [r.getMessage() for r in caplog.records] == [
        "x 1",
        "y",
        "x 4 (and 2 more like it in the last 5 s)",
    ]
