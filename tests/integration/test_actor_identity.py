"""Actor identity across machines, with real processes: two `actor` commands without id flags
join with distinct ids and disjoint task streams; an explicit id already alive is refused with
one line and exit 2, and the running actor goes on."""

from __future__ import annotations

import pytest

from tests.runtime_helpers import SMALL_MODEL, TINY, StatusWatcher, kill_group, spawn_cli

pytestmark = pytest.mark.slow


def test_two_actor_commands_without_ids_get_distinct_ids_and_tasks(tmp_path, free_port):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--run-id", "ident", *TINY, *SMALL_MODEL]
    learner = spawn_cli(
        [
            "learner",
            "--listen",
            endpoint,
            "--run-dir",
            str(tmp_path / "run"),
            "--env-steps",
            "1000000",
            *common,
        ],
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
        [
            "learner",
            "--listen",
            endpoint,
            "--run-dir",
            str(tmp_path / "run"),
            "--env-steps",
            "1000000",
            *common,
        ],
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
