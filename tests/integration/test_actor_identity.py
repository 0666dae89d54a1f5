"""Actor identity across machines, with real processes: two `actor` commands without id flags
join with distinct ids and disjoint task streams; an explicit id already alive is refused with
one line and exit 2, and the running actor goes on; of two started at one instant with one id,
one is refused."""

from __future__ import annotations

import pytest

from tests.runtime_helpers import (
    SMALL_MODEL,
    TINY,
    StatusWatcher,
    kill_group,
    learner_args,
    spawn_cli,
    wait_until,
)

pytestmark = pytest.mark.slow


def test_two_actor_commands_without_ids_get_distinct_ids_and_tasks(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "ident", *TINY, *SMALL_MODEL]
    learner = spawn_cli(
        learner_args(endpoint, tmp_path / "run", *common),
        tmp_path / "learner.log",
    )
    # The same command twice, as on two machines.
    a = spawn_cli(["actor", "--connect", endpoint, *common], tmp_path / "a.log")
    b = spawn_cli(["actor", "--connect", endpoint, *common], tmp_path / "b.log")
    w = StatusWatcher(endpoint, "ident")
    seeds: dict[int, set[int]] = {}

    def two_actors_played_episodes(w):
        for m in w.actors(fresh_s=2.0):
            if m.get("task_seed") is not None:
                seeds.setdefault(m["id"], set()).add(m["task_seed"])
        return (
            w.learner is not None
            and w.learner["actors_alive"] == 2
            and len(seeds) == 2
            and all(len(s) >= 3 for s in seeds.values())
        )

    try:
        assert w.wait_for(two_actors_played_episodes, 240), (w.learner, seeds)
    finally:
        w.close()
        for p in (a, b, learner):
            kill_group(p)
    first, second = seeds.values()
    assert not first & second, "two actors played the same task"


def test_an_explicit_id_already_alive_is_refused(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "dup", *TINY]
    learner = spawn_cli(
        learner_args(endpoint, tmp_path / "run", *common),
        tmp_path / "learner.log",
    )
    first = spawn_cli(
        ["actor", "--connect", endpoint, "--actor-id-base", "5", *common], tmp_path / "first.log"
    )
    w = StatusWatcher(endpoint, "dup")
    second = None
    try:
        assert w.wait_for(
            lambda w: any(m["id"] == 5 and m["env_steps"] > 0 for m in w.actors()), 180
        )
        second = spawn_cli(
            ["actor", "--connect", endpoint, "--actor-id-base", "5", *common],
            tmp_path / "second.log",
        )
        assert second.wait(timeout=120) == 2
        assert w.wait_for(lambda w: any(m["id"] == 5 for m in w.actors(fresh_s=1.5)), 30)
        pid = next(m["pid"] for m in w.actors() if m["id"] == 5)
        w.pump(3.0)
        # The running actor goes on (it may be paused by the UTD limiter: progress is not the
        # point): same process, fresh status, still the learner's one member.
        assert w.wait_for(
            lambda w: any(m["id"] == 5 and m["pid"] == pid for m in w.actors(fresh_s=1.5)), 30
        )
        assert first.poll() is None and w.learner["actors_alive"] == 1
    finally:
        w.close()
        for p in (first, second, learner):
            if p is not None:
                kill_group(p)
    text = (tmp_path / "second.log").read_text()
    refusals = [line for line in text.splitlines() if "actor id 5 is already alive" in line]
    assert len(refusals) == 1, text
    assert "Traceback" not in text


def test_two_actors_started_at_one_instant_with_one_id_leave_one(tmp_path, free_port):
    """Both wait for the learner, so both reach it at once: each claim must see the other's
    token, declared after its own check (before, both passed the check and both ran as 5)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "race", *TINY, *SMALL_MODEL]
    actors = [
        spawn_cli(
            ["actor", "--connect", endpoint, "--actor-id-base", "5", *common],
            tmp_path / f"actor{i}.log",
        )
        for i in range(2)
    ]
    learner = None
    w = None
    try:
        learner = spawn_cli(
            learner_args(endpoint, tmp_path / "run", *common),
            tmp_path / "learner.log",
        )
        assert wait_until(lambda: any(a.poll() is not None for a in actors), 120, 0.2), (
            "neither actor refused id 5"
        )
        refused = [a for a in actors if a.poll() is not None]
        assert [a.returncode for a in refused] == [2]
        (running,) = [a for a in actors if a.poll() is None]
        w = StatusWatcher(endpoint, "race")
        assert w.wait_for(
            lambda w: (
                w.learner is not None
                and w.learner["actors_alive"] == 1
                and any(m["id"] == 5 for m in w.actors(fresh_s=1.5))
            ),
            60,
        ), w.learner
        assert running.poll() is None
    finally:
        if w is not None:
            w.close()
        for p in (*actors, learner):
            if p is not None:
                kill_group(p)
    i = actors.index(refused[0])
    text = (tmp_path / f"actor{i}.log").read_text()
    assert sum("actor id 5 is already alive" in line for line in text.splitlines()) == 1, text
    assert "Traceback" not in text


def test_a_restart_waits_out_its_predecessors_token(tmp_path, free_port):
    """The token of the process a supervisor restarts can outlive it by the 10 s lease: the
    restart waits for that one token to go, then joins as the same id (before: exit 2)."""
    import json
    import subprocess
    import sys

    from dclpp_dist.config import load_config
    from dclpp_dist.transport.keys import Keys
    from dclpp_dist.transport.zenoh_bus import ZenohBus
    from tests.runtime_helpers import child_env

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    learner = spawn_cli(
        learner_args(endpoint, tmp_path / "run", "--run-id", "restart", *TINY),
        tmp_path / "learner.log",
    )
    cfg = load_config([], ["run.run_id=restart", *TINY[1::2]])
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.to_dict()))
    old = ZenohBus.open("client", connect=[endpoint], connect_timeout_ms=60_000)
    lingering = old.declare_alive(Keys("restart").alive("actor", 5, "old"))
    log_path = tmp_path / "actor.log"
    # The supervisor's restart, as ActorPool starts it: holder and predecessor named.
    script = (
        "import json, sys; from dclpp_dist.runtime.processes import Endpoints, actor_entry; "
        "actor_entry(json.load(open(sys.argv[1])), 5, Endpoints(connect=(sys.argv[2],)), "
        "holder='new', predecessor='old')"
    )
    with open(log_path, "w") as out:
        actor = subprocess.Popen(
            [sys.executable, "-c", script, str(tmp_path / "cfg.json"), endpoint],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=child_env(),
            start_new_session=True,
        )
    w = StatusWatcher(endpoint, "restart")
    try:
        waiting = lambda: "waiting up to" in log_path.read_text()  # noqa: E731
        wait_until(lambda: waiting() or actor.poll() is not None, 120, 0.1)
        assert waiting(), f"exit {actor.poll()}: {log_path.read_text()[-2000:]}"
        w.pump(2.0)
        assert actor.poll() is None and not any(m["id"] == 5 for m in w.actors())
        lingering.close()
        assert w.wait_for(lambda w: any(m["id"] == 5 for m in w.actors(fresh_s=1.5)), 60)
        assert actor.poll() is None
    finally:
        w.close()
        old.close()
        kill_group(actor)
        kill_group(learner)
    assert "already alive" not in log_path.read_text()
