"""The learner's shutdown (`processes.finish_learner`) writes the final checkpoint, sends the
final control, closes the bus and writes the run-log entry even when the ingest thread died."""

from __future__ import annotations

import time

import pytest

from dclpp_dist.learning.checkpoint import list_checkpoints
from dclpp_dist.runtime.processes import finish_learner
from dclpp_dist.runtime.run_log import read_run_log
from dclpp_dist.transport.bus import BusClosed
from dclpp_dist.transport.messages import decode_control
from tests.unit.runtime.test_learner_node import _node_for_fake_actors

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_shutdown_completes_after_the_ingest_thread_died(tmp_path):
    node, bus = _node_for_fake_actors(tmp_path, ingest_thread=True)
    fleet = bus.connect()
    control = fleet.subscribe(node.keys.control(), capacity=4, newest_only=True)

    def broken_decode(key, payload):
        raise MemoryError("out of memory while decoding")

    node._ingest._decode = broken_decode
    fleet.put(node.keys.transitions(0), b"any frame")
    deadline = time.monotonic() + 10
    while node._ingest.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(RuntimeError) as crash:
        node.poll()  # the loop's poll: the error reaches the training thread
    while control.try_recv() is not None:
        pass

    path = finish_learner(node, bus, tmp_path, crash.value, flush_s=0.0)

    assert path is not None and path.exists() and list_checkpoints(tmp_path) == [path]
    last = None
    while (item := control.try_recv()) is not None:
        last = item
    assert last is not None and decode_control(last[1]).pause  # the final control went out
    with pytest.raises(BusClosed):
        bus.put(node.keys.status("learner", 0), b"")
    event = read_run_log(tmp_path)[-1]
    assert event["event"] == "crashed" and event["mode"] == "learner"
    assert "ingest thread failed" in event["reason"] and "MemoryError" in event["reason"]
    fleet.close()


def test_a_clean_shutdown_logs_stop(tmp_path):
    node, bus = _node_for_fake_actors(tmp_path)
    path = finish_learner(node, bus, tmp_path, flush_s=0.0)
    assert path is not None and path.exists()
    event = read_run_log(tmp_path)[-1]
    assert event["event"] == "stop" and event["reason"] is None
