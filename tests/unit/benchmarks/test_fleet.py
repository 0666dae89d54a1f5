"""Synthetic actors (wire-valid chunks, pacing), fleet helpers and the large-fleet status view."""

from __future__ import annotations

import numpy as np
import pytest

from dclpp_dist.benchmarks.fleet import percentile, weights_latency
from dclpp_dist.benchmarks.fleet_run import connect_endpoint, split_ids
from dclpp_dist.benchmarks.synthetic_actor import (
    EPISODE_STEPS,
    SyntheticActor,
    make_transition_pool,
)
from dclpp_dist.runtime.status import StatusPublisherState, decode_status
from dclpp_dist.runtime.status_summary import FULL_TABLE_MAX_ACTORS, format_summary, format_view
from dclpp_dist.transport.auth import Credentials
from dclpp_dist.transport.local_bus import LocalBus
from dclpp_dist.transport.messages import (
    Control,
    SequenceTracker,
    TransitionSpec,
    Weights,
    decode_transitions,
    encode_control,
    encode_weights,
)

SPEC = TransitionSpec(n_bins=90, channels=3)
SECRET = b"0123456789abcdef0123"
CREDS = Credentials(secret=SECRET)


def test_split_ids_deals_every_actor_once_in_nearly_equal_groups():
    groups = split_ids(10, 4)
    assert [len(g) for g in groups] == [3, 3, 2, 2]
    assert sorted(i for g in groups for i in g) == list(range(10))
    assert split_ids(2, 8) == [[0], [1]]


def test_connect_endpoint_maps_a_wildcard_listen_to_loopback():
    assert connect_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/[::]:7447") == "tcp/127.0.0.1:7447"
    assert connect_endpoint("tcp/10.0.0.2:9") == "tcp/10.0.0.2:9"


def test_percentile_and_latency_from_the_first_sighting():
    assert percentile([], 95) is None
    assert percentile([3.0, 1.0, 2.0], 50) == 2.0
    seen = {5: 100.0, 6: 200.0}
    results = {
        "0": {"adopted": [[5, 100.5], [6, 201.0]]},
        "1": {"adopted": [[5, 99.9]]},
    }  # actor 1 saw v5 first; never got v6
    lat, missed = weights_latency(seen, results, since=0.0, until=300.0)
    assert sorted(round(x, 3) for x in lat) == [0.0, 0.6, 1.0]
    assert missed == 1


def make_actor(bus, actor_id=3, rate=100.0, chunk=50, secret=SECRET, credit_chunks=None):
    """A synthetic actor; credit_chunks None: no ingest credit (no learner grants any here)."""
    pool = make_transition_pool(SPEC, n=400, seed=1)
    return SyntheticActor(
        "r1",
        bus,
        actor_id,
        pool,
        rate_steps_per_s=rate,
        chunk_transitions=chunk,
        expected_shapes={"w": (2,)},
        secret=secret,
        credit_chunks=credit_chunks,
    )


def test_synthetic_actor_waits_for_the_learner_then_paces_valid_chunks():
    bus = LocalBus()
    learner_chunks = bus.subscribe("dclpp/r1/transitions/*", capacity=1000)
    weights = Weights(
        version=4,
        motion_lambda=1.0,
        warm_start_done=True,
        arrays={"w": np.ones(2, np.float32)},
        epoch=5,
    )
    frame = encode_weights(weights, seal=CREDS.seal("r1", "dclpp/r1/weights"))
    bus.serve("dclpp/r1/weights/latest", lambda: frame)
    actor = make_actor(bus)
    assert actor.poll(0.0) == 0 and learner_chunks.try_recv() is None  # no learner yet
    token = bus.declare_alive("dclpp/r1/alive/learner/0")
    actor.poll(0.0)
    assert actor.policy_version == 4 and actor.mode == "policy"  # fetched at join
    sent = sum(actor.poll(t) for t in np.arange(1, 1002) * 0.01)
    assert sent == 20  # 10.01 s x 100 steps/s / 50 per chunk (the 4-chunk cap never reached)
    tracker = SequenceTracker()
    episodes = 0
    while (item := learner_chunks.try_recv()) is not None:
        check = CREDS.actor_check("r1", item[0])
        chunk = decode_transitions(item[1], SPEC, key_actor_id=3, check=check)
        assert chunk.learner_epoch == 5  # the epoch of the learner it heard
        verdict = tracker.observe(
            chunk.actor_id,
            chunk.incarnation,
            chunk.seq,
            chunk.first_transition_index,
            chunk.n_transitions,
        )
        assert verdict.accepted and verdict.lost == 0
        assert (chunk.policy_version == 4).all()
        episodes += len(chunk.episodes)
    assert tracker.lost_transitions == 0
    assert episodes == 1000 // EPISODE_STEPS
    token.close()


def test_synthetic_actor_obeys_hold_and_pause_and_rejects_forged_weights():
    bus = LocalBus()
    bus.declare_alive("dclpp/r1/alive/learner/0")
    actor = make_actor(bus)
    actor.held = True
    assert sum(actor.poll(t) for t in np.arange(0.0, 5.0, 0.1)) == 0
    actor.held = False
    bus.put_latest(
        "dclpp/r1/weights",
        encode_weights(
            Weights(
                version=9,
                motion_lambda=1.0,
                warm_start_done=True,
                arrays={"w": np.ones(2, np.float32)},
            ),
            seal=Credentials(secret=b"wrong-secret-wrong").seal("r1", "dclpp/r1/weights"),
        ),
    )
    actor.poll(5.0)
    assert actor.weights_rejected == 1 and actor.policy_version == -1


def test_synthetic_actor_status_is_a_valid_actor_status():
    bus = LocalBus()
    status = bus.subscribe("dclpp/r1/status/**", capacity=4)
    actor = make_actor(bus)
    actor.poll(0.0)
    message = decode_status(status.try_recv()[1])
    assert message is not None and message["role"] == "actor" and message["id"] == 3


def _actor_status(i: int, host: str, rate: float, now: float, age: float = 0.5) -> dict:
    state = StatusPublisherState(run_id="r", role="actor", id=i)
    state.host = host
    m = state.message(
        env_steps=10 * i,
        env_steps_per_s=rate,
        episodes=i,
        policy_version=i % 3,
        transitions_sent=10 * i,
        mode="policy",
        paused=False,
    )
    m["time"] = now - age
    return m


def test_large_fleet_view_is_bounded_with_per_host_rows_and_exact_totals():
    now = 1000.0
    messages = {
        f"a{i}": _actor_status(
            i, f"host{i % 40}", 100.0 - (i == 7) * 90, now, age=5.0 if i == 11 else 0.5
        )
        for i in range(256)
    }
    text = format_view(messages, now)
    lines = text.splitlines()
    assert len(lines) < 30  # not 256 rows
    assert "learner: not seen" in lines[0]
    assert "... and 20 more hosts" in text
    assert "slowest: 7@host7 10.0/s" in text
    total = lines[-1]
    assert total.startswith("total: 256 actors on 40 hosts (1 stale)")
    assert f"env_steps {sum(10 * i for i in range(256))}" in total
    assert f"{255 * 100.0 + 10.0:.1f} steps/s" in total
    small = {k: m for k, m in list(messages.items())[:FULL_TABLE_MAX_ACTORS]}
    assert len(format_view(small, now).splitlines()) == FULL_TABLE_MAX_ACTORS + 3


def test_summary_host_row_counts_actors_and_versions():
    now = 50.0
    messages = {f"a{i}": _actor_status(i, "h", 1.0, now) for i in range(3)}
    row = [
        line
        for line in format_summary(messages, now).splitlines()
        if line.split() and line.split()[0] == "h"
    ][0].split()
    assert row[1:4] == ["3", "0", "0"] and row[7] == "0-2"


def test_cpu_lists_parse_and_bad_ones_are_refused():
    import argparse
    import os

    from dclpp_dist.benchmarks.fleet import cpu_list

    first = min(os.sched_getaffinity(0))
    assert cpu_list(str(first)) == {first}
    assert cpu_list(f"{first}-{first}") == {first}
    for bad in ("x", "1-0", "-1", "4096"):
        with pytest.raises(argparse.ArgumentTypeError):
            cpu_list(bad)


def test_pin_restricts_every_thread_of_a_process():
    import os
    import subprocess
    import sys
    import time

    from dclpp_dist.benchmarks.fleet_run import pin

    cpu = min(os.sched_getaffinity(0))
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import threading, time\n"
            "threading.Thread(target=time.sleep, args=(30,), daemon=True).start()\n"
            "time.sleep(30)",
        ]
    )
    try:
        deadline = time.monotonic() + 20
        while len(os.listdir(f"/proc/{child.pid}/task")) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        pin(child.pid, {cpu})
        tids = [int(t) for t in os.listdir(f"/proc/{child.pid}/task")]
        assert len(tids) >= 2 and all(os.sched_getaffinity(t) == {cpu} for t in tids)
    finally:
        child.kill()
        child.wait(10)


def test_synthetic_actor_sends_only_within_its_ingest_credit_and_says_it_waits():
    bus = LocalBus()
    chunks = bus.subscribe("dclpp/r1/transitions/*", capacity=1000)
    bus.declare_alive("dclpp/r1/alive/learner/0")
    actor = make_actor(bus, secret=None, credit_chunks=3)

    def control(credits, counter):
        frame = encode_control(Control(False, 0, 0, epoch=5, counter=counter, credits=credits))
        bus.put_latest("dclpp/r1/control", frame)

    control((), 0)
    sent = sum(actor.poll(t) for t in np.arange(0, 500) * 0.01)  # 5 s: 10 chunks offered
    assert sent == 3 and actor.waiting_credit and actor.mode == "waiting_credit"
    control(((3, actor.incarnation, 5), (3, actor.incarnation + 1, 99)), 1)
    assert actor.poll(5.0) == 2 and actor.seq == 5 and actor.waiting_credit
    control(((3, actor.incarnation, 100),), 2)
    assert actor.poll(5.01) == 2  # the owed steps, capped at 4 chunks: no burst beyond
    seqs = []
    while (item := chunks.try_recv()) is not None:
        seqs.append(decode_transitions(item[1], SPEC, key_actor_id=3).seq)
    assert seqs == list(range(7))
    assert not actor.waiting_credit and actor.mode == "pid"
