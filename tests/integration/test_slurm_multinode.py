"""launch/slurm/train_multinode.sbatch on a real 2-node Slurm cluster: the learner on node1, two
actors on node2 over `srun`; the status topic shows both actors with their node, and every
process exits 0 when the run ends. Skipped where no Slurm answers (.ci/slurm_setup.sh)."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from tests.runtime_helpers import wait_until
from tests.slurm_helpers import REPO, cancel, job_info, require_slurm, slurm_env, wait_job_state

pytestmark = [pytest.mark.slurm, pytest.mark.slow]

RUN_ID = "slurm_multinode"
COMMON = [
    "--variant",
    "b0",
    "--run-id",
    RUN_ID,
    "--config",
    "configs/smoke.yaml",
    "--set",
    "run.warmup_episodes=1",
    "--set",
    "scenario.max_steps=60",
    "--set",
    "sac.utd_ratio=0.25",
]


def statuses(port: int) -> list[dict]:
    proc = subprocess.run(
        [sys.executable, "-m", "dclpp_dist", "status", "--run-id", RUN_ID, "--once", "--json"]
        + ["--connect", f"tcp/127.0.0.1:{port}", "--timeout", "20"],
        capture_output=True,
        text=True,
        timeout=90,
        env=slurm_env(),
    )
    return [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]


def test_learner_on_node1_and_two_actors_on_node2(tmp_path, free_port):
    require_slurm()
    port = free_port()
    run_dir = tmp_path / "run"
    log = tmp_path / "job.out"
    env = dict(
        slurm_env(),
        DCLPP_RUN_DIR=str(run_dir),
        DCLPP_PORT=str(port),
        DCLPP_ACTORS_PER_NODE="2",
        DCLPP_LEARNER_ARGS="--env-steps 300",
        DCLPP_PYTHON=sys.executable,
    )
    sub = subprocess.run(
        ["sbatch", "--parsable", "--nodes=2", f"--output={log}", f"--chdir={REPO}"]
        + ["launch/slurm/train_multinode.sbatch", *COMMON],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
        env=env,
    )
    assert sub.returncode == 0, sub.stderr
    job = sub.stdout.strip().split(";")[0]
    submitted = time.monotonic()
    seen: dict[str, dict] = {}

    def two_actors_on_node2() -> bool:
        for m in statuses(port):
            seen[f"{m['role']}/{m['id']}"] = m
        learner = [m for m in seen.values() if m["role"] == "learner"]
        actors = [m for m in seen.values() if m["role"] == "actor"]
        return bool(learner) and learner[-1]["actors_alive"] >= 2 and len(actors) >= 2

    try:
        assert wait_until(two_actors_on_node2, 420, step_s=2), (seen, log.read_text())
        alive_s = time.monotonic() - submitted
        state = wait_job_state(job, {"COMPLETED", "FAILED", "CANCELLED", "TIMEOUT"}, 600, 2)
    finally:
        cancel(job)
    out = log.read_text()
    learner = next(m for m in seen.values() if m["role"] == "learner")
    actors = [m for m in seen.values() if m["role"] == "actor"]
    assert learner["slurm_node"] == "node1" and learner["slurm_job"] == job, learner
    assert {m["slurm_node"] for m in actors} == {"node2"}, actors
    assert state == "COMPLETED", (state, job_info(job), out)
    assert job_info(job).get("ExitCode", "0:0") == "0:0", out
    assert "learner exited 0" in out and "actors exited 0" in out, out
    events = [json.loads(line) for line in (run_dir / "run_log.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events] == ["start", "stop"], events
    assert events[-1]["stopped_by"] == "finished" and events[-1]["env_steps"] >= 300
    assert events[0]["slurm"]["node"] == "node1" and events[0]["slurm"]["job"] == job
    print(
        f"slurm multinode: submission to actors_alive 2 {alive_s:.0f} s, to the job's end "
        f"{time.monotonic() - submitted:.0f} s; {out.count(chr(10))} lines of job output:\n{out}"
    )
