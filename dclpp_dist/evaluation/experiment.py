"""The paper's experiment grid: train every (variant, seed), evaluate every run, report over all.

`plan(grid, root)` is pure apart from reading run directories: it says what each run needs.

    grid = Grid(variants=("e3", "b0"), seeds=(1, 2), env_steps=200_000, actors=2)
    for action in plan(grid, "runs/paper"):
        print(action.kind, action.run_dir)    # train / resume / skip, then evaluate, then report

A run counts as finished when it holds a checkpoint at or beyond `env_steps`; one with
checkpoints but none that far is resumed (`train --resume RUN_DIR`); one without starts afresh.
`run_grid` executes a plan: trainings as subprocesses (K at once, each on its own free port,
output in `<run_dir>/train.log`), then evaluation of every run that has checkpoints (already
evaluated checkpoints are skipped), then the report in `<root>/report`.
"""

from __future__ import annotations

import logging
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dclpp_dist.learning.checkpoint import checkpoint_steps, list_checkpoints

log = logging.getLogger("dclpp.experiment")

REPORT_DIR = "report"
TRAIN_LOG = "train.log"
POLL_S = 1.0
STOP_WAIT_S = 120.0


@dataclass(frozen=True)
class Grid:
    """What the experiment runs; `env_steps` is the resolved target of every run."""

    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    env_steps: int
    actors: int | None = None
    """`train --actors` (None: the config's run.actors)."""
    tasks: int = 100
    """Validation tasks per evaluated checkpoint."""
    overrides: tuple[str, ...] = ()
    """`--set k=v` passed to every training."""
    config_files: tuple[str, ...] = ()
    """`--config FILE` passed to every training."""
    device: str | None = None
    """`train --device` (None: the config's sac.device)."""


@dataclass(frozen=True)
class Action:
    """One step of the plan. kind: train, resume, skip (training), evaluate, report."""

    kind: str
    run_dir: Path
    variant: str = ""
    seed: int = 0
    reason: str = ""
    run_dirs: tuple[Path, ...] = field(default_factory=tuple)
    """report only: the runs it covers."""

    @property
    def run_id(self) -> str:
        return run_name(self.variant, self.seed)


def run_name(variant: str, seed: int) -> str:
    """`b0_prec`, 3 -> `b0_prec_seed3` (the run directory name and Zenoh run id)."""
    return f"{variant}_seed{seed}"


def training_state(run_dir: Path, env_steps: int) -> tuple[str, str]:
    """(kind, reason) of a run directory: skip (finished), resume or train."""
    found = list_checkpoints(run_dir)
    if not found:
        return "train", "no checkpoint yet"
    newest = max(checkpoint_steps(p) for p in found)
    if newest >= env_steps:
        return "skip", f"finished ({newest} >= {env_steps} env steps)"
    return "resume", f"newest checkpoint at {newest} of {env_steps} env steps"


def plan(grid: Grid, root: str | Path) -> list[Action]:
    """Training actions in grid order (variant-major), one evaluate per run, then one report."""
    root = Path(root)
    trainings, evaluations = [], []
    for variant in grid.variants:
        for seed in grid.seeds:
            run_dir = root / run_name(variant, seed)
            kind, reason = training_state(run_dir, grid.env_steps)
            trainings.append(Action(kind, run_dir, variant, seed, reason))
            evaluations.append(Action("evaluate", run_dir, variant, seed))
    report = Action(
        "report",
        root / REPORT_DIR,
        reason="all runs",
        run_dirs=tuple(a.run_dir for a in evaluations),
    )
    return [*trainings, *evaluations, report]


def train_command(
    action: Action,
    grid: Grid,
    port: int | None,
    python: str = sys.executable,
    auto_resume: bool = False,
) -> list[str]:
    """The `train` subprocess command line of a train or resume action.

    `auto_resume` (a Slurm task, which may be requeued): `--auto-resume --run-dir` whatever the
    run directory holds now. `port` None: no `--listen` (the caller appends it).
    """
    if action.kind not in ("train", "resume"):
        raise ValueError(f"{action.kind} is not a training action")
    cmd = [python, "-m", "dclpp_dist", "train", "--variant", action.variant]
    for f in grid.config_files:
        cmd += ["--config", str(f)]
    # The grid's own settings come last so that they win over a user's --set.
    for text in (*grid.overrides, f"run.seed={action.seed}"):
        cmd += ["--set", text]
    if auto_resume:
        cmd += ["--auto-resume", "--run-dir", str(action.run_dir)]
    elif action.kind == "resume":
        cmd += ["--resume", str(action.run_dir)]
    else:
        cmd += ["--run-dir", str(action.run_dir)]
    cmd += ["--run-id", action.run_id, "--env-steps", str(grid.env_steps)]
    if port is not None:
        cmd += ["--listen", f"tcp/127.0.0.1:{port}"]
    if grid.actors:
        cmd += ["--actors", str(grid.actors)]
    if grid.device:
        cmd += ["--device", grid.device]
    return cmd


def free_port(taken: set[int] = frozenset()) -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago and is not in `taken`."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        if port not in taken:
            return port


@dataclass
class _Running:
    action: Action
    process: subprocess.Popen
    port: int
    log_file: object
    started: float


def run_trainings(
    actions: Sequence[Action],
    grid: Grid,
    parallel: int = 1,
    should_stop: Callable[[], bool] = lambda: False,
    say: Callable[[str], None] = print,
) -> dict[Path, int]:
    """Run the train/resume actions, `parallel` at once; returns {run_dir: exit code}."""
    queue = [a for a in actions if a.kind in ("train", "resume")]
    running: list[_Running] = []
    codes: dict[Path, int] = {}
    try:
        while (queue or running) and not should_stop():
            while queue and len(running) < max(1, parallel):
                action = queue.pop(0)
                port = free_port({r.port for r in running})
                action.run_dir.mkdir(parents=True, exist_ok=True)
                log_file = open(action.run_dir / TRAIN_LOG, "ab")
                cmd = train_command(action, grid, port)
                say(
                    f"[experiment] {action.kind} {action.run_id} on port {port} "
                    f"(log {action.run_dir / TRAIN_LOG})"
                )
                process = subprocess.Popen(
                    cmd, stdout=log_file, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
                )
                running.append(_Running(action, process, port, log_file, time.monotonic()))
            time.sleep(POLL_S)
            for r in list(running):
                code = r.process.poll()
                if code is None:
                    continue
                running.remove(r)
                r.log_file.close()
                codes[r.action.run_dir] = code
                took = time.monotonic() - r.started
                say(
                    f"[experiment] {r.action.run_id} {'finished' if code == 0 else 'FAILED'} "
                    f"(exit {code}, {took:.0f} s)"
                )
    finally:
        # Ctrl-C or a stop request: let each training write its final checkpoint (SIGINT).
        for r in running:
            if r.process.poll() is None:
                r.process.send_signal(2)
        for r in running:
            try:
                codes[r.action.run_dir] = r.process.wait(STOP_WAIT_S)
            except subprocess.TimeoutExpired:
                r.process.kill()
                codes[r.action.run_dir] = r.process.wait()
            r.log_file.close()
    return codes


def run_grid(
    grid: Grid,
    root: str | Path,
    parallel: int = 1,
    workers: int | None = None,
    say: Callable[[str], None] = print,
    should_stop: Callable[[], bool] = lambda: False,
    train: bool = True,
) -> dict:
    """Train, evaluate and report the grid under `root`; returns a summary dict.

    `train` False (`--skip-training`, the Slurm report job): evaluate and report the runs as
    they are, unfinished ones included.
    """
    from dclpp_dist.evaluation.evaluate import evaluate_run
    from dclpp_dist.evaluation.report import make_report
    from dclpp_dist.runtime.run_log import read_run_log

    actions = plan(grid, root)
    for a in actions:
        if a.kind == "skip":
            say(f"[experiment] skip {a.run_id}: {a.reason}")
        elif a.kind == "resume" and not train:
            say(f"[experiment] {a.run_id} is not finished: {a.reason}")
    codes = run_trainings(actions, grid, parallel, should_stop, say) if train else {}
    failed = sorted(str(d) for d, c in codes.items() if c != 0)
    evaluated: list[Path] = []
    stopped_early: list[Path] = []
    for a in actions:
        if a.kind != "evaluate" or should_stop():
            continue
        if not list_checkpoints(a.run_dir):
            if read_run_log(a.run_dir):  # it started: every run started is reported
                say(
                    f"[experiment] no checkpoints in {a.run_dir}: not evaluated; reported as "
                    f"stopped before its first checkpoint"
                )
                stopped_early.append(a.run_dir)
            else:
                say(f"[experiment] no checkpoints in {a.run_dir}: not evaluated")
            continue
        docs = evaluate_run(a.run_dir, grid.tasks, workers, _progress(say))
        say(f"[experiment] evaluated {len(docs)} new checkpoint(s) of {a.run_id}")
        evaluated.append(a.run_dir)
    report = None
    if evaluated and not should_stop():
        report = make_report(evaluated + stopped_early, Path(root) / REPORT_DIR)
        say(report["table"].rstrip("\n"))
    return {
        "trained": sorted(str(d) for d, c in codes.items() if c == 0),
        "failed": failed,
        "evaluated": [str(d) for d in evaluated],
        "skipped": [str(a.run_dir) for a in actions if a.kind == "skip"],
        "report": None if report is None else str(Path(root) / REPORT_DIR),
    }


def _progress(say: Callable[[str], None]):
    def progress(label: str, done: int, total: int, successes: int) -> None:
        if done == total:
            say(f"[evaluate {label}] {done}/{total} tasks  success {100 * successes / done:.0f}%")

    return progress


__all__ = [
    "Action",
    "Grid",
    "checkpoint_steps",
    "plan",
    "run_grid",
    "run_name",
    "run_trainings",
    "train_command",
    "training_state",
]
