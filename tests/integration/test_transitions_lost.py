"""A real learner counts lost transitions exactly: chunks with a sequence gap produce a
non-zero `transitions_lost` on its status topic, and nothing else is rejected."""

from __future__ import annotations

import pytest

from dclpp_dist.transport.messages import encode_transitions
from tests.integration.test_hostile import T, make_chunk
from tests.runtime_helpers import TINY, StatusWatcher, kill_group, learner_args, spawn_cli

pytestmark = pytest.mark.slow


def test_a_sequence_gap_is_counted_as_lost_transitions(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    learner = spawn_cli(
        learner_args(endpoint, tmp_path / "run", "--run-id", "hostile", *TINY),
        tmp_path / "learner.log",
    )
    w = StatusWatcher(endpoint, "hostile")
    try:
        assert w.wait_for(lambda w: w.learner is not None, 120), (
            tmp_path / "learner.log"
        ).read_text()[-2000:]
        # seq 0, 1, then 4 and 5: chunks 2 and 3 (2 x T transitions) never arrive.
        for seq in (0, 1, 4, 5):
            w.bus.put(w.keys.transitions(0), encode_transitions(make_chunk(seq)))
        assert w.wait_for(lambda w: w.learner["env_steps"] == 4 * T, 30), w.learner
        m = w.learner
        assert m["transitions_lost"] == 2 * T
        assert m["messages_rejected"] == 0
    finally:
        w.close()
        kill_group(learner)
    assert (
        f"actor 0: {2 * T} transitions lost before seq 4" in (tmp_path / "learner.log").read_text()
    )
