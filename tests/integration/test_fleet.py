"""`bench fleet` machinery with real processes: 16 synthetic actors in 4 processes, one learner.

One run (module fixture, about a minute on a loaded 2-core box) is observed from outside like
`dclpp-dist status` does; the tests then check what it saw. Waits are generous but bounded:
the learner publishes its status once a second and the box is shared, so the kill test allows
KILL_DETECT_BOUND_S for the drop to show (the issue's goal is 3 s; the measured time is printed).
"""

from __future__ import annotations

import argparse
import time

import pytest

pytestmark = pytest.mark.slow

N, K, RATE = 16, 4, 50.0
KILL_DETECT_BOUND_S = 10.0
DRAIN_TIMEOUT_S = 60.0


def _config(tmp_path):
    from dclpp_dist.benchmarks.fleet import make_config

    args = argparse.Namespace(
        actors=N,
        variant="b0",
        run_id="fleet-test",
        collect_only=True,
        config=[],
        overrides=[
            "transport.chunk_transitions=25",
            "transport.weights_every_s=1",
            "replay.capacity=50000",
        ],
    )
    return make_config(args, tmp_path / "run")


@pytest.fixture(scope="module")
def observed(tmp_path_factory):
    from dclpp_dist.benchmarks.fleet_run import FleetRun
    from dclpp_dist.benchmarks.live_run import free_endpoint

    tmp = tmp_path_factory.mktemp("fleet")
    seen: dict = {}
    with FleetRun(
        _config(tmp),
        tmp / "run",
        n_actors=N,
        processes=K,
        rate_steps_per_s=RATE,
        listen=free_endpoint(),
        secret=b"fleet-test-secret-0123",
    ) as fleet:
        fleet.start_fleet()
        fleet.wait_for(
            lambda f: f.learner["actors_alive"] == N and len(f.actors()) == N,
            90.0,
            f"{N} actors alive",
        )
        joined = time.time()
        seen["version_at_join"] = fleet.learner["policy_version"]
        fleet.pump(10.0)
        seen["alive_after_join"] = [
            m["actors_alive"] for m in fleet.learner_history if m["time"] > joined
        ]
        # Phase 1: hold the fleet; everything sent must arrive, and the weights reach everyone.
        fleet.set_hold(True)
        sent = fleet.sent_total()
        seen["sent_phase1"] = sent
        fleet.wait_for(lambda f: f.learner["env_steps"] >= sent, DRAIN_TIMEOUT_S, "ingest")
        fleet.pump(1.5)
        seen["ingested_phase1"] = fleet.learner["env_steps"]
        seen["lost_phase1"] = fleet.learner["transitions_lost"]
        seen["rejected_phase1"] = fleet.learner["messages_rejected"]
        v_ref = fleet.learner["policy_version"]
        seen["version_ref"] = v_ref
        fleet.wait_for(
            lambda f: (
                len(f.actors()) == N
                and all(a["policy_version"] >= v_ref for a in f.actors().values())
            ),
            30.0,
            "every actor to adopt the learner's weights",
        )
        seen["actor_versions"] = {i: a["policy_version"] for i, a in fleet.actors().items()}
        killed_at_hold = fleet.sent_total([0])
        # Phase 2: resume, then SIGKILL the process holding group 0 while it sends.
        fleet.set_hold(False)
        fleet.pump(2.0)
        n_killed = fleet.kill_group(0)
        t_kill = time.time()
        fleet.wait_for(
            lambda f: f.learner["actors_alive"] == N - n_killed and f.learner["time"] > t_kill,
            KILL_DETECT_BOUND_S,
            "actors_alive to drop",
        )
        seen["kill_detect_s"] = time.time() - t_kill
        seen["n_killed"] = n_killed
        fleet.pump(4.0)
        seen["alive_after_kill"] = [
            m["actors_alive"]
            for m in fleet.learner_history
            if m["time"] > t_kill + seen["kill_detect_s"]
        ]
        fleet.set_hold(True)
        survivors = fleet.sent_total(list(range(1, K)))
        killed_final = fleet.sent_total([0])
        fleet.wait_for(
            lambda f: f.learner["env_steps"] >= survivors + killed_at_hold,
            DRAIN_TIMEOUT_S,
            "ingest after the kill",
        )
        fleet.pump(2.0)
        seen.update(
            survivors=survivors,
            killed_at_hold=killed_at_hold,
            killed_final=killed_final,
            ingested_phase2=fleet.learner["env_steps"],
            lost_phase2=fleet.learner["transitions_lost"],
            rejected_phase2=fleet.learner["messages_rejected"],
        )
        results = fleet.stop_fleet()
        seen["results"] = results
    print({k: v for k, v in seen.items() if k not in ("results", "actor_versions")})
    return seen


def test_small_fleet_all_alive_nothing_lost_ingest_equals_offered_weights_everywhere(observed):
    assert observed["alive_after_join"] and set(observed["alive_after_join"]) == {N}
    assert observed["sent_phase1"] > N * RATE * 5  # the fleet really sent (>= half its rate)
    assert observed["ingested_phase1"] == observed["sent_phase1"]
    assert observed["lost_phase1"] == 0 and observed["rejected_phase1"] == 0
    assert observed["version_ref"] > observed["version_at_join"]  # weights were broadcast
    assert len(observed["actor_versions"]) == N
    assert min(observed["actor_versions"].values()) >= observed["version_ref"]


def test_killing_one_fleet_process_drops_exactly_its_actors_and_loses_nothing_else(observed):
    n_killed = observed["n_killed"]
    assert n_killed == N // K
    assert observed["kill_detect_s"] <= KILL_DETECT_BOUND_S
    assert observed["alive_after_kill"] and set(observed["alive_after_kill"]) == {N - n_killed}
    got = observed["ingested_phase2"] - observed["survivors"]
    # Every survivor transition arrived; of the killed process, at least what it sent before
    # the hold and at most what its put() calls returned for.
    assert observed["killed_at_hold"] <= got <= observed["killed_final"]
    # Survivors lose nothing; the killed actors' chunks that never arrived may be counted lost
    # (their last status's `transitions_sent`, 10 s after they left), never more than that.
    assert 0 <= observed["lost_phase2"] <= observed["killed_final"] - got
    assert observed["rejected_phase2"] == 0
    survivors = [r for r in observed["results"].values()]
    assert len(survivors) == N - n_killed
    assert sum(r["transitions_sent"] for r in survivors) == observed["survivors"]
