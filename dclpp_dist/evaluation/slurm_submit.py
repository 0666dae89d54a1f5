"""`experiment --launcher slurm`: write the grid's batch scripts under ROOT/slurm and submit them.

    summary = submit_grid(grid, "runs/paper", SlurmOptions(partition="gpu"), actors=2)
    # {"array_job": "123", "report_job": "124", "runs": [...], "skipped": [...]}

The runs that are not finished (`experiment.plan`: train or resume) become one array job; a
report job follows it with `--dependency=afterany:<array>`. Finished runs are skipped, so running
the command again resubmits only what is left. With `dry_run` the scripts are written and printed,
nothing is submitted. Every submission is appended to ROOT/slurm/submissions.jsonl.
"""

from __future__ import annotations

import datetime
import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.experiment import Grid, plan
from dclpp_dist.evaluation.slurm_scripts import (
    ARRAY_SCRIPT,
    REPORT_SCRIPT,
    SLURM_DIR,
    SlurmOptions,
    array_script,
    report_script,
)

SUBMISSIONS = "submissions.jsonl"


def parse_job_id(sbatch_stdout: str) -> str:
    """`sbatch --parsable` prints `ID` or `ID;CLUSTER`: the ID (UserError if there is none)."""
    text = sbatch_stdout.strip().splitlines()[-1] if sbatch_stdout.strip() else ""
    job = text.split(";")[0].strip()
    if not job.isdigit():
        raise UserError(f"sbatch printed no job id: {sbatch_stdout.strip()!r}")
    return job


def sbatch(script: Path, *options: str) -> str:
    """Submit `script` with `options`; its job id."""
    if shutil.which("sbatch") is None:
        raise UserError("--launcher slurm: no `sbatch` on PATH (run it on a Slurm login node)")
    proc = subprocess.run(
        ["sbatch", "--parsable", *options, str(script)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        raise UserError(f"sbatch {script.name} failed: {proc.stderr.strip() or proc.stdout}")
    return parse_job_id(proc.stdout)


def submit_grid(
    grid: Grid,
    root: str | Path,
    opts: SlurmOptions,
    actors: int,
    dry_run: bool = False,
    say: Callable[[str], None] = print,
    python: str = sys.executable,
    workdir: Path | None = None,
    submit: Callable[..., str] = sbatch,
) -> dict:
    """Write ROOT/slurm/*.sbatch; unless `dry_run`, submit the array and the report job."""
    root = Path(root).absolute()
    workdir = Path.cwd() if workdir is None else Path(workdir)
    opts = opts.check()
    actions = plan(grid, root)
    runs = [a for a in actions if a.kind in ("train", "resume")]
    skipped = [a for a in actions if a.kind == "skip"]
    for a in skipped:
        say(f"[experiment] skip {a.run_id}: {a.reason}")
    slurm_dir = root / SLURM_DIR
    (slurm_dir / "logs").mkdir(parents=True, exist_ok=True)
    scripts: dict[str, Path] = {}
    if runs:
        scripts["array"] = slurm_dir / ARRAY_SCRIPT
        scripts["array"].write_text(array_script(grid, runs, opts, root, workdir, actors, python))
    scripts["report"] = slurm_dir / REPORT_SCRIPT
    scripts["report"].write_text(report_script(grid, opts, root, workdir, actors, python))
    summary: dict = {
        "runs": [str(a.run_dir) for a in runs],
        "skipped": [str(a.run_dir) for a in skipped],
        "scripts": {k: str(v) for k, v in scripts.items()},
        "array_job": None,
        "report_job": None,
    }
    if dry_run:
        for name, path in scripts.items():
            say(f"# ---- {path} ({name} job, not submitted)")
            say(path.read_text().rstrip("\n"))
        return summary
    dependency: tuple[str, ...] = ()
    if runs:
        summary["array_job"] = submit(scripts["array"])
        dependency = (f"--dependency=afterany:{summary['array_job']}",)
        say(
            f"[experiment] submitted array job {summary['array_job']}: "
            + ", ".join(f"{i}={a.run_id}" for i, a in enumerate(runs))
        )
    summary["report_job"] = submit(scripts["report"], *dependency)
    say(
        f"[experiment] submitted report job {summary['report_job']}"
        + (f" (after array job {summary['array_job']})" if runs else "")
        + f": {root / 'report'}; watch with `squeue -n {_name(scripts)}` "
        f"or `dclpp-dist status --run-id <run>`"
    )
    record = {
        "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        **summary,
    }
    with open(slurm_dir / SUBMISSIONS, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")
    return summary


def _name(scripts: dict[str, Path]) -> str:
    from dclpp_dist.evaluation.slurm_scripts import job_name

    return job_name(scripts["report"].parent.parent)
