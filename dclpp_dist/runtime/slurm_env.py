"""Where a process runs in Slurm, read from the environment Slurm gives every job step.

    slurm_ids({"SLURM_JOB_ID": "17", "SLURM_ARRAY_JOB_ID": "12", "SLURM_ARRAY_TASK_ID": "3",
               "SLURMD_NODENAME": "node2", "SLURM_RESTART_COUNT": "1"})
    -> {"job": "12_3", "job_id": 17, "array_job_id": 12, "array_task_id": 3, "node": "node2",
        "restart_count": 1}

Outside Slurm (no SLURM_JOB_ID) it is {}. `job` is the id that names this task to `scontrol`
and `squeue` (`<array>_<task>` in an array, else the job id). `SLURM_RESTART_COUNT` is unset on a
job's first run, so `restart_count` is 0 then. The run log and the status topic carry these.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

_INTS = {
    "job_id": "SLURM_JOB_ID",
    "array_job_id": "SLURM_ARRAY_JOB_ID",
    "array_task_id": "SLURM_ARRAY_TASK_ID",
}


def _int(text: str | None) -> int | None:
    try:
        return int(text) if text is not None else None
    except ValueError:
        return None


def slurm_ids(environ: Mapping[str, str] | None = None) -> dict[str, int | str]:
    """The job, array task, node and restart count of this process; {} outside Slurm."""
    env = os.environ if environ is None else environ
    if not env.get("SLURM_JOB_ID"):
        return {}
    out: dict[str, int | str] = {}
    for key, name in _INTS.items():
        value = _int(env.get(name))
        if value is not None:
            out[key] = value
    out["job"] = slurm_job(env)
    node = env.get("SLURMD_NODENAME") or ""
    if node:
        out["node"] = node
    out["restart_count"] = _int(env.get("SLURM_RESTART_COUNT")) or 0
    return out


def slurm_job(environ: Mapping[str, str] | None = None) -> str:
    """`<array job>_<task>` inside an array task, else the job id; "" outside Slurm."""
    env = os.environ if environ is None else environ
    array_job, task = env.get("SLURM_ARRAY_JOB_ID"), env.get("SLURM_ARRAY_TASK_ID")
    if array_job and task:
        return f"{array_job}_{task}"
    return env.get("SLURM_JOB_ID", "")
