"""The experiment grid's Slurm batch scripts: one array job of trainings, one report job.

    opts = SlurmOptions(partition="gpu", time="1-00:00:00", cpus_per_run=3, gpus_per_run=1)
    array_script(grid, runs, opts, root, workdir, actors=2)   # bash; task i trains runs[i]
    report_script(grid, opts, root, workdir)                  # bash; submitted afterany:<array>

Array task i runs `train --auto-resume` for runs[i], then `evaluate` on its checkpoints. The
array is submitted with `--requeue` and `--signal=B:TERM@<lead>`: SIGTERM reaches the batch shell
`signal_lead_s` before the time limit (at a preemption or `scontrol requeue` it reaches every
process of the job). The shell passes it on to `train`, whose learner writes its checkpoint and
replay and stops; a run that is not finished then requeues its own array task
`${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}` (`scontrol requeue $SLURM_JOB_ID` would requeue the
whole array), which resumes from that checkpoint. A task that finds its run trained already only
evaluates. The report job (`experiment --skip-training`) evaluates what is left and writes
ROOT/report over every run that started. Pure text: nothing here calls Slurm.
"""

from __future__ import annotations

import re
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.experiment import REPORT_DIR, Action, Grid, train_command

SLURM_DIR = "slurm"
"""ROOT/slurm: the scripts, the submission record and the jobs' output (logs/)."""
ARRAY_SCRIPT = "train_array.sbatch"
REPORT_SCRIPT = "report.sbatch"
DEFAULT_SIGNAL_LEAD_S = 300
"""SIGTERM this long before the time limit: a final checkpoint and its replay fit in it (the
notes measured the signal up to a minute early, never late)."""

_TIME = re.compile(r"^(?:(\d+)-)?(\d+)(?::(\d+))?(?::(\d+))?$")


def slurm_time_s(text: str) -> int:
    """Slurm's time formats in seconds: M, M:S, H:M:S, D-H, D-H:M, D-H:M:S (UserError if not)."""
    m = _TIME.match(text.strip())
    if not m:
        raise UserError(
            f"--time {text!r}: expected minutes, MM:SS, HH:MM:SS, D-HH, D-HH:MM or D-HH:MM:SS"
        )
    days, a, b, c = (int(g) if g is not None else None for g in m.groups())
    if days is None:  # M, M:S, H:M:S
        parts = [p for p in (a, b, c) if p is not None]
        if len(parts) == 1:
            return parts[0] * 60
        if len(parts) == 2:
            return parts[0] * 60 + parts[1]
        return parts[0] * 3600 + parts[1] * 60 + parts[2]
    return days * 86400 + (a or 0) * 3600 + (b or 0) * 60 + (c or 0)  # D-H[:M[:S]]


@dataclass(frozen=True)
class SlurmOptions:
    """How the grid's jobs ask Slurm for resources (`experiment --launcher slurm` flags)."""

    partition: str | None = None
    time: str | None = None
    """Time limit of each array task (Slurm format); None: the partition's default."""
    cpus_per_run: int | None = None
    """CPUs of each array task; None: one per actor plus one for the learner."""
    gpus_per_run: int = 0
    """GPUs of each array task (`--gres=gpu:G`); the learner then runs on `cuda`."""
    sbatch_args: tuple[str, ...] = ()
    """Extra sbatch options, each one `#SBATCH` line (e.g. `--account=proj`, `--qos=long`)."""
    signal_lead_s: int = DEFAULT_SIGNAL_LEAD_S
    parallel: int | None = None
    """At most this many array tasks at once (`--array=...%K`); None: as many as Slurm allows."""
    eval_workers: int | None = None
    """`evaluate --workers` in each task and the report job; None: the task's CPUs."""

    def check(self) -> SlurmOptions:
        """self, or a UserError naming every bad option."""
        errors = []
        if self.time is not None:
            try:
                limit_s = slurm_time_s(self.time)
            except UserError as exc:
                errors.append(str(exc))
            else:
                if limit_s <= self.signal_lead_s:
                    errors.append(
                        f"--time {self.time} is not longer than --signal-lead "
                        f"{self.signal_lead_s} s: the run would be stopped at once"
                    )
        for arg in self.sbatch_args:
            if not arg.startswith("-") or "\n" in arg:
                errors.append(f"--sbatch-arg {arg!r}: expected one sbatch option, e.g. --qos=long")
        if self.partition is not None and not re.fullmatch(r"[\w.,-]+", self.partition):
            errors.append(f"--partition {self.partition!r}: not a partition name")
        if errors:
            raise UserError("; ".join(errors))
        return self

    def cpus(self, actors: int) -> int:
        return self.cpus_per_run or actors + 1

    def workers(self, actors: int) -> int:
        return self.eval_workers or self.cpus(actors)


def job_name(root: Path) -> str:
    """`dclpp-<root's name>`: what `squeue` shows for the grid's jobs."""
    return "dclpp-" + (re.sub(r"[^\w.-]", "_", Path(root).absolute().name) or "grid")


def _header(options: list[str], comment: str) -> str:
    lines = ["#!/bin/bash", *(f"#SBATCH {o}" for o in options)]
    lines += [f"# {line}".rstrip() for line in comment.splitlines()]
    return "\n".join(lines) + "\n"


def _common_options(opts: SlurmOptions, workdir: Path) -> list[str]:
    out = []
    if opts.partition:
        out.append(f"--partition={opts.partition}")
    if opts.time:
        out.append(f"--time={opts.time}")
    out.append(f"--chdir={workdir}")
    return out


def _array_range(n: int, parallel: int | None) -> str:
    spec = "0" if n == 1 else f"0-{n - 1}"
    return spec + (f"%{parallel}" if parallel else "")


def _quote(args: Sequence[str]) -> str:
    return " ".join(shlex.quote(str(a)) for a in args)


ARRAY_BODY = r"""
set -uo pipefail
[ -n "${SLURM_ARRAY_TASK_ID:-}" ] || { echo "dclpp: submit this script with sbatch" >&2; exit 2; }
TASK="${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
say() { echo "[dclpp $(date +%FT%T)] $TASK $RUN (restart ${SLURM_RESTART_COUNT:-0}, node ${SLURMD_NODENAME:-?}): $*"; }
finished() {  # as `experiment` judges it: the newest checkpoint is at or past ENV_STEPS
    local newest
    newest=$(ls "$RUN_DIR/checkpoints" 2>/dev/null | grep -E '^step_[0-9]{9}\.pt$' | sort | tail -n 1)
    [ -n "$newest" ] && [ "$((10#${newest:5:9}))" -ge "$ENV_STEPS" ]
}
stopping=0
child=
on_term() {
    stopping=1
    say "SIGTERM: stopping at a checkpoint"
    [ -z "$child" ] || kill -TERM "$child" 2>/dev/null
}
trap on_term TERM
step() {  # LOG CMD...: CMD in the background, so that the trap runs at once; its exit code
    local log=$1 rc=0
    shift
    "$@" >>"$log" 2>&1 &
    child=$!
    wait "$child" || rc=$?
    while [ "$rc" -gt 128 ] && kill -0 "$child" 2>/dev/null; do
        rc=0
        wait "$child" || rc=$?
    done
    child=
    return "$rc"
}
requeue() {  # this array task only: requeueing $SLURM_JOB_ID would requeue the whole array
    local info state restarts
    info=$(scontrol show job -o "$TASK" 2>/dev/null)
    state=$(grep -o 'JobState=[A-Z_]*' <<<"$info" | head -n 1)
    restarts=$(grep -o 'Restarts=[0-9]*' <<<"$info" | head -n 1 | cut -d= -f2)
    # Restarts already past this session's count: a preemption or `scontrol requeue`, which
    # Slurm requeues itself. RUNNING: --signal's lead before the time limit, requeued here.
    # Anything else (COMPLETING, CANCELLED): `scancel`, the user's stop, not requeued.
    if [ "${restarts:-0}" -gt "${SLURM_RESTART_COUNT:-0}" ]; then
        say "stopped at a checkpoint; Slurm requeued the task: it resumes from there"
        exit 0
    fi
    if [ "$state" != JobState=RUNNING ]; then
        say "stopped at a checkpoint (${state:-JobState=?}, e.g. scancel): not requeued (run the experiment again to resume)"
        exit 143
    fi
    say "not finished: requeueing array task $TASK (it resumes from its checkpoint)"
    scontrol requeue "$TASK" && exit 0
    say "scontrol requeue $TASK refused: run the experiment again to resume"
    exit 75
}

mkdir -p "$RUN_DIR"
say "started"
if finished; then
    say "trained already ($ENV_STEPS env steps)"
else
    [ "$stopping" = 0 ] || requeue  # the signal came before the training started
    PORT=$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
    say "train --auto-resume, learner on tcp/127.0.0.1:$PORT (output in $RUN_DIR/train.log)"
    rc=0
    step "$RUN_DIR/train.log" "$PY" -m dclpp_dist train "${TRAIN[@]}" --listen "tcp/127.0.0.1:$PORT" || rc=$?
    if ! finished; then
        [ "$stopping" = 0 ] || requeue
        say "train exited $rc before $ENV_STEPS env steps (see $RUN_DIR/train.log)"
        exit $((rc ? rc : 1))
    fi
    say "trained ($ENV_STEPS env steps)"
fi
[ "$stopping" = 0 ] || requeue
say "evaluate (output in $RUN_DIR/evaluate.log)"
rc=0
step "$RUN_DIR/evaluate.log" "$PY" -m dclpp_dist evaluate "$RUN_DIR" "${EVALUATE[@]}" || rc=$?
[ "$stopping" = 0 ] || requeue
if [ "$rc" -ne 0 ]; then
    say "evaluate exited $rc (see $RUN_DIR/evaluate.log)"
    exit "$rc"
fi
say "done"
"""


def array_script(
    grid: Grid,
    runs: Sequence[Action],
    opts: SlurmOptions,
    root: Path,
    workdir: Path,
    actors: int,
    python: str = sys.executable,
) -> str:
    """The array job: task i trains and evaluates runs[i] (train or resume actions)."""
    if not runs:
        raise ValueError("an array job needs at least one run")
    root, cpus = Path(root).absolute(), opts.cpus(actors)
    options = [
        f"--job-name={job_name(root)}",
        f"--array={_array_range(len(runs), opts.parallel)}",
        "--ntasks=1",
        f"--cpus-per-task={cpus}",
    ]
    if opts.gpus_per_run:
        options.append(f"--gres=gpu:{opts.gpus_per_run}")
    options += _common_options(opts, workdir)
    options += [
        "--requeue",
        f"--signal=B:TERM@{opts.signal_lead_s}",
        "--open-mode=append",
        f"--output={root / SLURM_DIR / 'logs' / 'train_%A_%a.out'}",
        *opts.sbatch_args,
    ]
    comment = (
        "Written by `dclpp-dist experiment --launcher slurm`: one array task per (variant, seed)\n"
        "trains with `train --auto-resume`, then evaluates its run's checkpoints. SIGTERM\n"
        "(preemption, or --signal's lead before --time) stops the run at a checkpoint with its\n"
        "replay; an unfinished run then requeues its own array task and resumes from there."
    )
    extra = ["--threads", str(max(1, cpus - actors))]
    if opts.gpus_per_run and not grid.device:
        extra += ["--device", "cuda"]
    cases = []
    for i, action in enumerate(runs):
        cmd = train_command(action, grid, None, python, auto_resume=True)
        train = _quote([*cmd[4:], *extra])
        cases.append(
            f"    {i}) RUN={shlex.quote(action.run_id)} "
            f"RUN_DIR={shlex.quote(str(Path(action.run_dir).absolute()))}\n"
            f"       TRAIN=({train}) ;;"
        )
    evaluate = ["--tasks", str(grid.tasks), "--workers", str(opts.workers(actors))]
    settings = [
        "export PYTHONUNBUFFERED=1 MPLBACKEND=Agg",
        f"PY={shlex.quote(python)}",
        f"ENV_STEPS={grid.env_steps}",
        f"EVALUATE=({_quote(evaluate)})",
        'case "${SLURM_ARRAY_TASK_ID:-}" in',
        *cases,
        "    *) RUN=? RUN_DIR=; TRAIN=() ;;",
        "esac",
        '[ -n "$RUN_DIR" ] || { echo "dclpp: no run for array task ${SLURM_ARRAY_TASK_ID:-?}" >&2; exit 2; }',
    ]
    return _header(options, comment) + "\n".join(settings) + "\n" + ARRAY_BODY


def experiment_args(grid: Grid, root: Path) -> list[str]:
    """`experiment` flags that name this grid (the report job's command line)."""
    args = ["--root", str(Path(root).absolute())]
    args += ["--variants", ",".join(grid.variants), "--seeds", ",".join(map(str, grid.seeds))]
    args += ["--env-steps", str(grid.env_steps), "--tasks", str(grid.tasks)]
    for f in grid.config_files:
        args += ["--config", str(f)]
    for text in grid.overrides:
        args += ["--set", text]
    return args


def report_script(
    grid: Grid,
    opts: SlurmOptions,
    root: Path,
    workdir: Path,
    actors: int,
    python: str = sys.executable,
) -> str:
    """The report job: `experiment --skip-training` over the grid, after the array (afterany)."""
    root = Path(root).absolute()
    workers = opts.workers(actors)
    options = [
        f"--job-name={job_name(root)}-report",
        "--ntasks=1",
        f"--cpus-per-task={workers}",
        *_common_options(opts, workdir),
        f"--output={root / SLURM_DIR / 'logs' / 'report_%j.out'}",
        *opts.sbatch_args,
    ]
    comment = (
        "Written by `dclpp-dist experiment --launcher slurm`: once every training task has\n"
        f"ended, evaluates any checkpoint not yet evaluated and writes {root / REPORT_DIR}\n"
        "over every run of the grid that started (unfinished ones are marked as such)."
    )
    cmd = [python, "-m", "dclpp_dist", "experiment", "--skip-training"]
    cmd += [*experiment_args(grid, root), "--workers", str(workers)]
    body = ["set -uo pipefail", "export PYTHONUNBUFFERED=1 MPLBACKEND=Agg", f"exec {_quote(cmd)}"]
    return _header(options, comment) + "\n".join(body) + "\n"
