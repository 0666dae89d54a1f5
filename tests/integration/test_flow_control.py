"""Overload slows actors down, it never loses data: a synthetic fleet offering far more than
the learner ingests (everything pinned to one CPU, so the fleet's encoding outruns the
learner's decoding), over Zenoh on loopback, for OVERLOAD_S.

The actors must say they wait for credit, stay alive (constant `actors_alive`), and once the
fleet holds, everything they sent must have arrived, nothing lost or rejected.
"""

from __future__ import annotations

import argparse
import os
import time

import pytest

pytestmark = pytest.mark.slow

N, K, RATE = 8, 2, 4000.0
OVERLOAD_S = 30.0
DRAIN_TIMEOUT_S = 60.0


def _config(tmp_path):
    from dclpp_dist.benchmarks.fleet import make_config

    args = argparse.Namespace(
        actors=N,
        variant="b0",
        run_id="credit-test",
        collect_only=True,
        config=[],
        overrides=["transport.chunk_transitions=50", "replay.capacity=50000"],
    )
    return make_config(args, tmp_path / "run")


def test_an_overloaded_learner_slows_the_fleet_down_and_loses_nothing(tmp_path):
    from dclpp_dist.benchmarks.fleet_run import FleetRun
    from dclpp_dist.benchmarks.live_run import free_endpoint

    one_cpu = {min(os.sched_getaffinity(0))}
    with FleetRun(
        _config(tmp_path),
        tmp_path / "run",
        n_actors=N,
        processes=K,
        rate_steps_per_s=RATE,
        listen=free_endpoint(),
        secret=b"credit-test-secret-0123",
        learner_cpus=one_cpu,
        fleet_cpus=one_cpu,
    ) as fleet:
        fleet.start_fleet()
        fleet.wait_for(
            lambda f: f.learner["actors_alive"] == N and len(f.actors()) == N,
            90.0,
            f"{N} actors alive",
        )
        joined = time.time()
        waiting: set[int] = set()
        deadline = time.monotonic() + OVERLOAD_S
        while time.monotonic() < deadline:
            fleet.pump(0.2)
            waiting |= {i for i, a in fleet.actors().items() if a["mode"] == "waiting_credit"}
        alive = [m["actors_alive"] for m in fleet.learner_history if m["time"] > joined]
        fleet.set_hold(True)
        sent = fleet.sent_total()
        fleet.wait_for(lambda f: f.learner["env_steps"] >= sent, DRAIN_TIMEOUT_S, "ingest")
        fleet.pump(1.5)
        learner = fleet.learner
        offered = N * RATE * OVERLOAD_S
        print(
            f"sent {sent} of {offered:.0f} offered, ingested {learner['env_steps']}, "
            f"waiting_credit seen for {len(waiting)} actors, actors_alive {sorted(set(alive))}"
        )
        fleet.stop_fleet()
    assert waiting, "no actor ever waited for credit: the learner was not overloaded"
    assert alive and set(alive) == {N}
    assert learner["env_steps"] == sent
    assert learner["transitions_lost"] == 0 and learner["messages_rejected"] == 0
