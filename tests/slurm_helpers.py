"""A reachable Slurm cluster for the `slurm` tests (.ci/slurm_setup.sh starts one on loopback)."""

from __future__ import annotations

import functools
import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


@functools.cache
def slurm_unreachable() -> str:
    """Why no Slurm cluster answers here ("" when one does)."""
    if shutil.which("sbatch") is None or shutil.which("scontrol") is None:
        return "no sbatch/scontrol on PATH (.ci/slurm_setup.sh start DIR installs and starts Slurm)"
    try:
        proc = subprocess.run(
            ["sinfo", "-h", "-N", "-t", "idle,mix,alloc", "-o", "%N"],
            capture_output=True,
            text=True,
            timeout=15,
        )
    except subprocess.TimeoutExpired:
        return "sinfo did not answer in 15 s"
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return f"sinfo failed ({last[:160]}); is SLURM_CONF set? (.ci/slurm_setup.sh start DIR)"
    nodes = set(proc.stdout.split())
    if len(nodes) < 2:
        return f"the slurm tests need 2 nodes up, sinfo shows {sorted(nodes) or 'none'}"
    return ""


def require_slurm() -> None:
    reason = slurm_unreachable()
    if reason:
        pytest.skip(reason)


def slurm_env() -> dict:
    """The environment jobs are submitted with: this checkout's package first on the path."""
    path = os.environ.get("PYTHONPATH", "")
    return dict(
        os.environ,
        MPLBACKEND="Agg",
        OPENBLAS_NUM_THREADS="1",
        PYTHONUNBUFFERED="1",
        PYTHONPATH=f"{REPO}{os.pathsep}{path}" if path else str(REPO),
    )


def job_info(job: str) -> dict[str, str]:
    """`scontrol show job JOB` as {Key: value} ({} once Slurm forgot the job)."""
    proc = subprocess.run(
        ["scontrol", "show", "job", "-o", job], capture_output=True, text=True, timeout=15
    )
    if proc.returncode != 0:
        return {}
    return dict(re.findall(r"(\w+)=(\S*)", proc.stdout.splitlines()[0] if proc.stdout else ""))


def wait_job_state(job: str, states: set[str], timeout_s: float, step_s: float = 0.5) -> str:
    """The job's state once it is one of `states` (or the last one seen after `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    state = ""
    while time.monotonic() < deadline:
        state = job_info(job).get("JobState", "")
        if state in states:
            return state
        time.sleep(step_s)
    return state


def cancel(*jobs: str | None) -> None:
    ids = [j for j in jobs if j]
    if ids:
        subprocess.run(["scancel", "--full", *ids], capture_output=True, timeout=30)
