"""Overload slows actors down, it never loses data (issue 27 item 6), over Zenoh on loopback,
everything pinned to one CPU so that the fleet's encoding competes with the learner's decoding.

First the learner's ingest capacity is measured: a fleet offering far more than it can take
(PROBE_RATE per actor) for PROBE_S, and the learner's ingested transitions per second. Then a
fresh run's fleet offers about twice that capacity for OVERLOAD_S. The actors must say they wait
for credit, stay alive (constant `actors_alive`), send at about the capacity rather than at what
they offer, and once the fleet holds, everything they sent must have arrived, nothing lost or
rejected.
"""

from __future__ import annotations

import argparse
import os
import time

import pytest

pytestmark = pytest.mark.slow

N, K = 8, 2
PROBE_RATE = 4000.0
"""Env steps/s per actor while the capacity is measured: 32,000 t/s, several times it."""
WARM_S = 5.0
"""Seconds after the join before a window is measured (the first windows fill the queue)."""
PROBE_S = 15.0
OVERLOAD_S = 60.0
DRAIN_TIMEOUT_S = 60.0


def _config(tmp_path, name):
    from dclpp_dist.benchmarks.fleet import make_config

    args = argparse.Namespace(
        actors=N,
        variant="b0",
        run_id=f"credit-{name}",
        collect_only=True,
        config=[],
        overrides=["transport.chunk_transitions=50", "replay.capacity=50000"],
    )
    return make_config(args, tmp_path / name)


def _fleet(tmp_path, name, rate):
    from dclpp_dist.benchmarks.fleet_run import FleetRun
    from dclpp_dist.benchmarks.live_run import free_endpoint

    one_cpu = {min(os.sched_getaffinity(0))}
    return FleetRun(
        _config(tmp_path, name),
        tmp_path / name,
        n_actors=N,
        processes=K,
        rate_steps_per_s=rate,
        listen=free_endpoint(),
        secret=b"credit-test-secret-0123",
        learner_cpus=one_cpu,
        fleet_cpus=one_cpu,
    )


def _join_and_warm(fleet):
    fleet.start_fleet()
    fleet.wait_for(
        lambda f: f.learner["actors_alive"] == N and len(f.actors()) == N,
        90.0,
        f"{N} actors alive",
    )
    fleet.pump(WARM_S)


def _window(fleet, seconds):
    """Over `seconds`: the fleet's sent t/s (its exact counters), the learner's ingested t/s
    (its statuses), the actors seen waiting for credit and every `actors_alive` reported."""
    started, sent0, seen0 = time.monotonic(), fleet.sent_total(), len(fleet.learner_history)
    waiting: set[int] = set()
    while time.monotonic() - started < seconds:
        fleet.pump(0.2)
        waiting |= {i for i, a in fleet.actors().items() if a["mode"] == "waiting_credit"}
    sent_per_s = (fleet.sent_total() - sent0) / (time.monotonic() - started)
    history = fleet.learner_history[seen0:]
    first, last = history[0], history[-1]
    ingested_per_s = (last["env_steps"] - first["env_steps"]) / (last["time"] - first["time"])
    return sent_per_s, ingested_per_s, waiting, [m["actors_alive"] for m in history]


def test_a_fleet_offering_twice_the_capacity_falls_to_it_and_loses_nothing(tmp_path):
    with _fleet(tmp_path, "probe", PROBE_RATE) as fleet:
        _join_and_warm(fleet)
        _, capacity, probe_waiting, _ = _window(fleet, PROBE_S)
        fleet.stop_fleet()
    assert probe_waiting, "no actor waited for credit at 32,000 t/s: the probe did not saturate"

    rate = 2.0 * capacity / N
    with _fleet(tmp_path, "run", rate) as fleet:
        _join_and_warm(fleet)
        sent_per_s, ingested_per_s, waiting, alive = _window(fleet, OVERLOAD_S)
        fleet.set_hold(True)
        sent = fleet.sent_total()
        fleet.wait_for(lambda f: f.learner["env_steps"] >= sent, DRAIN_TIMEOUT_S, "ingest")
        fleet.pump(1.5)
        learner = fleet.learner
        print(
            f"capacity {capacity:.0f} t/s; offered {N * rate:.0f} t/s for {OVERLOAD_S:.0f} s: "
            f"sent {sent_per_s:.0f} t/s, ingested {ingested_per_s:.0f} t/s; sent {sent}, "
            f"ingested {learner['env_steps']}, waiting_credit seen for {len(waiting)} actors, "
            f"actors_alive {sorted(set(alive))}"
        )
        fleet.stop_fleet()
    assert waiting, "no actor ever waited for credit: the learner was not overloaded"
    assert alive and set(alive) == {N}
    assert learner["env_steps"] == sent
    assert learner["transitions_lost"] == 0 and learner["messages_rejected"] == 0
    # The actors' rate falls to the capacity, not to what they offer.
    assert sent_per_s <= 0.75 * N * rate
    assert 0.6 * capacity <= sent_per_s <= 1.4 * capacity
    # What is sent is what is ingested, give or take the credit windows in flight.
    assert abs(sent_per_s - ingested_per_s) <= 0.1 * ingested_per_s
