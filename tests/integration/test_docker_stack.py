"""The compose stack for real (marker `docker`): the image built offline, router + learner + 3
actors on the host network over loopback, an actor container killed, `down` then `up` resumed.

Runs only where a Docker daemon is reachable (else skipped with the reason). Every step has a
deadline and the stack is always removed with `down -v`. Figures it saw are printed as one JSON
line starting with `docker stack figures:` (see with `pytest -s`; docker/README.md quotes them).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COMPOSE_FILES = ["-f", "docker/compose.yaml", "-f", "docker/compose.loopback.yaml"]
IMAGE = "dclpp-dist:cpu"
CONFIG = "configs/compose_smoke.yaml"
BUILD_TIMEOUT_S = 1200
"""A cold build (no layer cached) took 5 min here: base image made, wheelhouse filled, 200 s build."""
STACK_BUDGET_S = 1500
"""All stack steps together, from the first `up` to the last check; `down -v` comes on top."""
STEP_TIMEOUT_S = 600
CLEANUP_TIMEOUT_S = 300


def docker_unavailable() -> str | None:
    """Why the stack cannot run here, or None."""
    if shutil.which("docker") is None:
        return "docker is not installed"
    try:
        info = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "docker info did not answer within 30 s"
    if info.returncode != 0:
        return "no Docker daemon reachable: " + (info.stderr.strip().splitlines() or ["?"])[-1]
    if compose_command() is None:
        return "neither `docker compose` (v2) nor `docker-compose` is installed"
    return None


def compose_command() -> list[str] | None:
    try:
        v2 = subprocess.run(["docker", "compose", "version"], capture_output=True, timeout=30)
        if v2.returncode == 0:
            return ["docker", "compose"]
    except (OSError, subprocess.TimeoutExpired):
        pass
    return ["docker-compose"] if shutil.which("docker-compose") else None


REASON = docker_unavailable()
pytestmark = [
    pytest.mark.docker,
    pytest.mark.slow,
    pytest.mark.skipif(REASON is not None, reason=f"docker: {REASON}"),
]


def run(argv, timeout_s=STEP_TIMEOUT_S, env=None, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, env=env)
    if check and r.returncode != 0:
        raise AssertionError(
            f"`{' '.join(argv)}` exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
        )
    return r


class Stack:
    """`docker compose` with our two files, one project name and the router's port."""

    def __init__(self, project: str, port: int, config: str | None = CONFIG):
        """`config` None: the stack a user starts, with compose.yaml's default config."""
        self.project, self.port = project, port
        self.deadline = time.monotonic() + STACK_BUDGET_S
        # Each stack its own run id: two stacks on one host network never share a key.
        self.env = dict(os.environ, DCLPP_ROUTER_PORT=str(port), DCLPP_RUN_ID=project)
        self.env.pop("DCLPP_CONFIG", None)
        if config is not None:
            self.env["DCLPP_CONFIG"] = config
        self.base = [*compose_command(), "-p", project, *COMPOSE_FILES]

    def left_s(self, timeout_s: float) -> float:
        """`timeout_s`, cut to what is left of the stack's budget (at least 1 s)."""
        return max(1.0, min(timeout_s, self.deadline - time.monotonic()))

    def __call__(self, *args, timeout_s=STEP_TIMEOUT_S, check=True):
        return run([*self.base, *args], self.left_s(timeout_s), self.env, check)

    def cleanup(self) -> subprocess.CompletedProcess:
        """`down -v`, with its own time: it runs after any failure, budget spent or not."""
        return run(
            [*self.base, "down", "-v", "--timeout", "60"], CLEANUP_TIMEOUT_S, self.env, check=False
        )

    def container_ids(self, service: str) -> list[str]:
        return self("ps", "-q", service).stdout.split()

    def logs(self) -> str:
        return run(
            [*self.base, "logs", "--no-color", "--tail", "40"], 120, self.env, check=False
        ).stdout

    def status(self) -> list[dict]:
        """The run's status objects via `dclpp-dist status --once --json` at the router's port."""
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "dclpp_dist",
                "status",
                "--connect",
                f"tcp/127.0.0.1:{self.port}",
                "--run-id",
                self.project,  # the stack's DCLPP_RUN_ID: without it, status looks in 'default'
                "--once",
                "--json",
                "--timeout",
                "15",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
        )
        if r.returncode != 0:
            return []
        return [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]

    def wait_for_learner(self, predicate, timeout_s: float, what: str) -> dict:
        """The first learner status that satisfies `predicate` (polled), or a failure."""
        deadline, seen = time.monotonic() + self.left_s(timeout_s), None
        while time.monotonic() < deadline:
            learners = [m for m in self.status() if m["role"] == "learner"]
            if learners:
                seen = learners[0]
                if predicate(seen):
                    return seen
            time.sleep(1.0)
        pytest.fail(
            f"{what}: not within {timeout_s:.0f} s (or the stack's budget of "
            f"{STACK_BUDGET_S} s); last learner status {seen}\n{self.logs()[-6000:]}"
        )


@pytest.fixture(scope="module")
def image():
    """docker/build.sh --local-base --offline: its wall time and the image size."""
    t0 = time.monotonic()
    r = run(
        ["bash", "docker/build.sh", "--local-base", "--offline"],
        BUILD_TIMEOUT_S,
        dict(os.environ, PYTHON=os.environ.get("PYTHON", sys.executable)),
    )
    took = time.monotonic() - t0
    size = int(run(["docker", "image", "inspect", "-f", "{{.Size}}", IMAGE]).stdout)
    return {
        "build_s": round(took, 1),
        "image_mb": round(size / 1e6),
        "build_steps": [ln for ln in r.stdout.splitlines() if ln.startswith("build.sh:")],
    }


DEFAULT_CONFIG_UPDATES = 1500
"""Past where the old default (eq. 5's eps = 1e-8) stopped on a non-finite critic state (300-500
updates), which told every actor `run_finished`: they exited 0, `restart: on-failure` left them
down, and the restarted learner saw `actors 0` for good."""


def test_default_stack_trains_past_the_warm_start(image, free_port):
    """The stack a user starts: compose.yaml's default config (configs/b0.yaml), 3 actors."""
    stack = Stack(f"dclpp-default-{os.getpid()}", free_port(), config=None)
    figures = {}
    try:
        t0 = time.monotonic()
        stack("up", "-d", "--scale", "actor=3")
        seen = stack.wait_for_learner(
            lambda m: m["updates"] >= DEFAULT_CONFIG_UPDATES and m["actors_alive"] == 3,
            900,
            f"default config: {DEFAULT_CONFIG_UPDATES} updates with 3 actors alive",
        )
        figures = {k: seen[k] for k in ("updates", "env_steps", "actors_alive", "run_finished")}
        figures["up_to_updates_s"] = round(time.monotonic() - t0, 1)
        assert not seen["run_finished"]
        learner_log = stack("logs", "--no-color", "learner", timeout_s=120).stdout
        assert "training stopped" not in learner_log, learner_log[-3000:]
        restarts = int(
            run(
                ["docker", "inspect", "-f", "{{.RestartCount}}", *stack.container_ids("learner")]
            ).stdout.split()[0]
        )
        assert restarts == 0, f"the learner restarted {restarts} times:\n{learner_log[-3000:]}"
    finally:
        down = stack.cleanup()
        print("docker default stack figures: " + json.dumps(figures), flush=True)
    assert down.returncode == 0, down.stderr[-2000:]


def test_stack_trains_survives_an_actor_kill_and_resumes_after_down_up(image, free_port):
    stack = Stack(f"dclpp-test-{os.getpid()}", free_port())
    figures = {"image": image, "compose": " ".join(compose_command())}
    volumes_before = set(run(["docker", "volume", "ls", "-q"]).stdout.split())
    try:
        t0 = time.monotonic()
        stack("up", "-d", "--scale", "actor=3")
        three = stack.wait_for_learner(
            lambda m: m["actors_alive"] == 3, 600, "learner actors_alive 3"
        )
        figures["first_3_alive_s"] = round(time.monotonic() - t0, 1)
        rising = stack.wait_for_learner(
            lambda m: (
                m["actors_alive"] == 3
                and m["updates"] > three["updates"]
                and m["env_steps"] > three["env_steps"]
                and m["updates"] > 0
            ),
            600,
            "updates and env steps rising with 3 actors",
        )
        figures["up"] = {
            k: rising[k] for k in ("actors_alive", "updates", "env_steps", "policy_version")
        }
        actors = stack.container_ids("actor")
        assert len(actors) == 3
        ids = {m["id"] for m in stack.status() if m["role"] == "actor"}
        assert len(ids) == 3, f"scaled actors share ids: {ids}"

        victim = actors[0]
        # SIGUSR1, not the default SIGKILL: Docker takes `docker kill` with SIGKILL (or the stop
        # signal) for a manual stop and then never restarts the container (measured: exited,
        # RestartCount 0); any other signal kills the actor like a crash.
        run(["docker", "kill", "--signal", "SIGUSR1", victim])
        t_kill, killed_at = time.monotonic(), time.time()
        alive_seen = []

        def three_again(m):
            alive_seen.append(m["actors_alive"])
            # A status published well after the kill, so that it counts the restarted actor.
            return m["actors_alive"] == 3 and m["time"] > killed_at + 3

        back = stack.wait_for_learner(three_again, 600, "actors_alive back to 3 after docker kill")
        figures["kill_to_3_alive_s"] = round(time.monotonic() - t_kill, 1)
        figures["actors_alive_seen_after_kill"] = sorted(set(alive_seen))
        restarts = int(run(["docker", "inspect", "-f", "{{.RestartCount}}", victim]).stdout)
        assert restarts >= 1, "the restart policy did not restart the killed actor"
        figures["after_kill"] = {k: back[k] for k in ("actors_alive", "updates", "env_steps")}
        figures["killed_actor_restarts"] = restarts

        before_down = stack.wait_for_learner(
            lambda m: m["updates"] > back["updates"], 600, "updates still rising"
        )["updates"]
        t_down = time.monotonic()
        stack("down", timeout_s=300)  # the volume stays: the learner's final checkpoint in it
        figures["down_s"] = round(time.monotonic() - t_down, 1)
        t_up = time.monotonic()
        stack("up", "-d", "--scale", "actor=3")
        resumed = stack.wait_for_learner(lambda m: True, 600, "a learner status after up")
        assert resumed["updates"] >= before_down > 0, (
            f"the learner restarted from {resumed['updates']} updates, not from its checkpoint "
            f"(>= {before_down})"
        )
        later = stack.wait_for_learner(
            lambda m: m["updates"] > resumed["updates"] and m["actors_alive"] == 3,
            600,
            "updates rising after the resume",
        )
        figures["resume"] = {
            "updates_before_down": before_down,
            "first_updates_after_up": resumed["updates"],
            "updates_later": later["updates"],
            "env_steps_later": later["env_steps"],
            "up_to_rising_s": round(time.monotonic() - t_up, 1),
        }
        learner_log = stack("logs", "--no-color", "learner", timeout_s=120).stdout
        assert f"--auto-resume: continuing the run in /runs/{stack.project}" in learner_log
    finally:
        down = stack.cleanup()
        left = run(
            [
                "docker",
                "ps",
                "-aq",
                "--filter",
                f"label=com.docker.compose.project={stack.project}",
            ],
            check=False,
        ).stdout.split()
        volumes_left = set(run(["docker", "volume", "ls", "-q"], check=False).stdout.split())
        print("docker stack figures: " + json.dumps(figures), flush=True)
    assert down.returncode == 0 and not left, f"`down -v` left {left}: {down.stderr[-2000:]}"
    assert volumes_left <= volumes_before, f"volumes left behind: {volumes_left - volumes_before}"
