"""`experiment --launcher slurm` on a real Slurm cluster: a 2-variant x 1-seed grid of the smoke
configuration as one array job, one task preempted mid-run (`scontrol requeue`) and resumed from
its checkpoint, then the report job. Skipped where no Slurm answers (.ci/slurm_setup.sh)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time

import pytest

from dclpp_dist.learning.checkpoint import checkpoint_steps, list_checkpoints
from dclpp_dist.runtime.run_log import read_run_log
from tests.runtime_helpers import wait_until
from tests.slurm_helpers import REPO, cancel, job_info, require_slurm, slurm_env, wait_job_state

pytestmark = [pytest.mark.slurm, pytest.mark.slow]

FIRST_UPDATE = re.compile(r"updates [1-9]")
ENV_STEPS = 400
CHECKPOINT_EVERY = 200
GRID = [
    "--config",
    "configs/smoke.yaml",
    "--variants",
    "e3,b0",
    "--seeds",
    "1",
    "--env-steps",
    str(ENV_STEPS),
    "--actors",
    "1",
    "--tasks",
    "2",
    "--workers",
    "1",
    "--cpus-per-run",
    "1",
    "--time",
    "30",
    "--signal-lead",
    "60",
    # Smoke, shortened: the first updates within a minute, a checkpoint every 200 env steps.
    "--set",
    f"run.checkpoint_every_env_steps={CHECKPOINT_EVERY}",
    "--set",
    "run.warmup_episodes=1",
    "--set",
    "scenario.max_steps=60",
    "--set",
    "sac.utd_ratio=0.25",
]


def experiment(root, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "dclpp_dist", "experiment", "--launcher", "slurm"]
        + ["--root", str(root), *GRID, *extra],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=REPO,
        env=slurm_env(),
    )


def learner_events(run_dir) -> list[dict]:
    return [e for e in read_run_log(run_dir) if e.get("mode") == "learner"]


def test_grid_as_array_job_survives_a_requeue_and_writes_the_report(tmp_path):
    require_slurm()
    root = tmp_path / "grid"
    dry = experiment(root, "--dry-run")
    assert dry.returncode == 0, dry.stderr
    assert "#SBATCH --array=0-1" in dry.stdout and "#SBATCH --requeue" in dry.stdout
    assert "--auto-resume" in dry.stdout and "scontrol requeue" in dry.stdout
    assert not list((root / "slurm" / "logs").iterdir())

    submitted = time.monotonic()
    sub = experiment(root, "--json")
    assert sub.returncode == 0, sub.stderr
    summary = json.loads(sub.stdout.strip().splitlines()[-1])
    array, report = summary["array_job"], summary["report_job"]
    victim = f"{array}_0"
    run_dir = root / "e3_seed1"
    seen: dict[str, float] = {}

    def checkpointed() -> bool:
        # The learner's progress line (every 10 s) first showing updates: the first update.
        log = run_dir / "train.log"
        if "update" not in seen and log.is_file() and FIRST_UPDATE.search(log.read_text()):
            seen["update"] = time.monotonic() - submitted
        return any(checkpoint_steps(p) >= CHECKPOINT_EVERY for p in list_checkpoints(run_dir))

    try:
        # Mid-run: after the first checkpoint (so updates have started), before the end.
        assert wait_until(checkpointed, 600, step_s=0.5), (run_dir / "train.log").read_text()[
            -3000:
        ]
        first_checkpoint_s = time.monotonic() - submitted
        assert job_info(victim)["JobState"] == "RUNNING"
        preempted = time.monotonic()
        subprocess.run(["scontrol", "requeue", victim], check=True, timeout=30)
        assert wait_until(lambda: len(learner_events(run_dir)) >= 2, 180, step_s=0.2)
        stopped_s = time.monotonic() - preempted
        # Slurm holds a requeued job ~2 min before it is eligible again: skip that in a test.
        assert wait_job_state(victim, {"PENDING"}, 180) == "PENDING", job_info(victim)

        def started_again() -> bool:
            if job_info(victim).get("JobState") != "PENDING":
                return True
            subprocess.run(
                ["scontrol", "update", f"JobId={victim}", "StartTime=now"], capture_output=True
            )
            return False

        assert wait_until(started_again, 120, step_s=0.5), job_info(victim)
        running_s = time.monotonic() - preempted
        assert wait_until(lambda: len(learner_events(run_dir)) >= 3, 300, step_s=0.5)
        resumed_s = time.monotonic() - preempted
        assert wait_job_state(report, {"COMPLETED", "FAILED", "CANCELLED"}, 900, 2) == "COMPLETED"
    finally:
        cancel(array, report)
    out = "\n".join(p.read_text() for p in sorted((root / "slurm" / "logs").iterdir()))
    for task in (victim, f"{array}_1"):
        assert job_info(task).get("JobState", "COMPLETED") == "COMPLETED", out

    first, stop, again, end = learner_events(run_dir)
    assert first["event"] == "start" and first["slurm"]["job"] == victim
    assert first["slurm"]["restart_count"] == 0 and first["slurm"]["array_task_id"] == 0
    assert stop["event"] == "stop" and stop["stopped_by"] == "SIGTERM", stop
    assert 0 < stop["env_steps"] < ENV_STEPS and stop["updates"] > 0, stop
    # Resumed from the checkpoint written at SIGTERM: the counters go on from there.
    assert again["event"] == "start" and again["resume"] is True
    assert again["slurm"]["restart_count"] == 1 and again["slurm"]["job"] == victim
    assert again["env_steps"] == stop["env_steps"] and again["updates"] == stop["updates"]
    assert end["event"] == "stop" and end["stopped_by"] == "finished", end
    assert end["updates"] > stop["updates"] and end["env_steps"] >= ENV_STEPS
    other = learner_events(root / "b0_seed1")
    assert [e["event"] for e in other] == ["start", "stop"], other
    assert "Slurm requeued the task" in out, out
    assert (root / "report").is_dir() and any((root / "report").iterdir())

    # Again: both runs are finished, so only the report job would be written.
    again_dry = experiment(root, "--dry-run")
    assert again_dry.returncode == 0, again_dry.stderr
    assert again_dry.stdout.count("skip") >= 2 or "skip" in again_dry.stderr
    assert "train_array.sbatch" not in again_dry.stdout
    print(
        f"slurm grid: submission to first update <= {seen.get('update', -1):.0f} s, "
        f"to first checkpoint {first_checkpoint_s:.0f} s; requeue to "
        f"checkpoint written and stopped {stopped_s:.0f} s, to running again {running_s:.0f} s "
        f"(requeue delay skipped), to resumed learner start {resumed_s:.0f} s; env steps lost "
        f"{stop['env_steps'] - again['env_steps']}"
    )


FAKE_PYTHON = """#!/bin/bash
# Stands in for python in the array script: a port for `-c`, a `train` that waits for SIGTERM.
case "$1" in
    -c) echo 40000 ;;
    -m) trap 'echo "train stopped by SIGTERM"; exit 0' TERM; echo "train running"
        while true; do sleep 0.2; done ;;
esac
"""


def fake_array_task(tmp_path, **options) -> tuple[str, object, object]:
    """Submit a one-task array script whose `train` only waits for SIGTERM: (task, train log,
    the task's output file)."""
    from dclpp_dist.evaluation.experiment import Grid, plan
    from dclpp_dist.evaluation.slurm_scripts import SlurmOptions, array_script

    fake = tmp_path / "python"
    fake.write_text(FAKE_PYTHON)
    fake.chmod(0o755)
    grid = Grid(variants=("b0",), seeds=(1,), env_steps=100, actors=1, tasks=1)
    runs = [a for a in plan(grid, tmp_path) if a.kind == "train"]
    opts = SlurmOptions(cpus_per_run=1, **options)
    script = tmp_path / "slurm" / "train_array.sbatch"
    (tmp_path / "slurm" / "logs").mkdir(parents=True)
    script.write_text(array_script(grid, runs, opts, tmp_path, tmp_path, 1, python=str(fake)))
    sub = subprocess.run(
        ["sbatch", "--parsable", str(script)], capture_output=True, text=True, timeout=60
    )
    assert sub.returncode == 0, sub.stderr
    task = f"{sub.stdout.strip().split(';')[0]}_0"
    return task, tmp_path / "b0_seed1" / "train.log", tmp_path / "slurm" / "logs"


def task_output(logs) -> str:
    return "\n".join(p.read_text() for p in sorted(logs.iterdir()))


def test_scancel_stops_a_task_without_requeueing_it(tmp_path):
    """A user's scancel is not a preemption: the task stops and stays cancelled."""
    require_slurm()
    task, train_log, logs = fake_array_task(tmp_path, signal_lead_s=10)
    try:
        assert wait_until(
            lambda: train_log.is_file() and "train running" in train_log.read_text(), 120, 0.2
        )
        subprocess.run(["scancel", task], check=True, timeout=30)
        state = wait_job_state(task, {"CANCELLED", "PENDING", "REQUEUED"}, 60, 0.2)
        time.sleep(3)  # a requeue would show by now
        state = job_info(task).get("JobState", state)
    finally:
        cancel(task)
    out = task_output(logs)
    assert state == "CANCELLED", (state, out)
    assert "not requeued" in out and "requeueing" not in out, out
    assert "train stopped by SIGTERM" in train_log.read_text()


def test_time_limit_signal_requeues_its_own_array_task(tmp_path):
    """--signal=B:TERM@<lead> before --time: the task stops and requeues itself (only itself)."""
    require_slurm()
    task, train_log, logs = fake_array_task(tmp_path, time="2", signal_lead_s=100)
    try:
        requeued = wait_until(lambda: "requeueing array task" in task_output(logs), 240, 0.5)
        info = job_info(task)
    finally:
        cancel(task)
    out = task_output(logs)
    assert requeued, (job_info(task), out)
    assert info.get("JobState") == "PENDING" and info.get("Restarts") == "1", (info, out)
    assert f"requeueing array task {task}" in out, out
