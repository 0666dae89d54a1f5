"""Evaluation during training: a loop that evaluates each new checkpoint of a run as it appears.

`train --eval-every N` runs `watcher_main` in a spawned, non-daemonic process (the evaluation
starts its own worker processes) and ends it with SIGTERM; an evaluation cut short writes
nothing, so the checkpoint is evaluated again by the next watcher or `dclpp-dist evaluate`.

    watch_and_evaluate(run_dir, tasks=100, workers=2, stop=lambda: done.is_set(), poll_s=5.0)
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path

from dclpp_dist.errors import UserError

log = logging.getLogger("dclpp.eval_watcher")

STOP_CHECK_S = 0.1


class _Stopped(Exception):
    """Raised from the progress callback to abandon an evaluation when asked to stop."""


def spaced(checkpoints: list[Path], every_env_steps: int, last_steps: int) -> list[Path]:
    """Those of `checkpoints` that start a new `every_env_steps` interval after `last_steps`."""
    chosen = []
    for checkpoint in checkpoints:
        steps = int(checkpoint.stem.split("_")[-1])
        if steps // every_env_steps > last_steps // every_env_steps:
            chosen.append(checkpoint)
            last_steps = steps
    return chosen


def watch_and_evaluate(
    run_dir: str | Path,
    tasks: int,
    workers: int | None,
    stop: Callable[[], bool],
    poll_s: float = 5.0,
    on_evaluated: Callable[[Path, dict], None] | None = None,
    every_env_steps: int = 1,
) -> list[Path]:
    """Evaluate every checkpoint of `run_dir` lacking results (one per `every_env_steps`), now and
    as new ones appear, until `stop()`; returns the checkpoints evaluated. A checkpoint that
    cannot be evaluated (corrupt, mismatched) is logged once and skipped."""
    from dclpp_dist.evaluation.evaluate import evaluate_checkpoint, pending_checkpoints

    def progress(_label: str, _done: int, _total: int, _successes: int) -> None:
        if stop():
            raise _Stopped

    evaluated: list[Path] = []
    failed: set[Path] = set()
    last_steps = -1
    while not stop():
        for checkpoint in spaced(pending_checkpoints(run_dir, tasks), every_env_steps, last_steps):
            if stop():
                break
            if checkpoint in failed:
                continue
            try:
                doc = evaluate_checkpoint(checkpoint, tasks, workers, progress)
            except _Stopped:
                break
            except UserError as exc:
                log.error("cannot evaluate %s: %s", checkpoint, exc)
                failed.add(checkpoint)
                continue
            evaluated.append(checkpoint)
            last_steps = int(checkpoint.stem.split("_")[-1])
            log.info(
                "evaluated %s: success %.0f%% on %d tasks",
                checkpoint.name,
                100 * doc["metrics"]["rates"]["success"],
                doc["n_tasks"],
            )
            if on_evaluated is not None:
                on_evaluated(checkpoint, doc)
        deadline = time.monotonic() + poll_s
        while not stop() and time.monotonic() < deadline:
            time.sleep(min(STOP_CHECK_S, poll_s))
    return evaluated


def watcher_main(
    run_dir: str,
    tasks: int,
    workers: int | None = None,
    poll_s: float = 5.0,
    every_env_steps: int = 1,
) -> int:
    """Process entry point: watch `run_dir` until SIGINT/SIGTERM."""
    from dclpp_dist.evaluation.evaluate import default_workers
    from dclpp_dist.runtime import wiring
    from dclpp_dist.runtime.processes import StopFlag

    wiring.setup_logging()
    stop = StopFlag().install()
    # Leave cores to the actors: at most two evaluation workers unless asked for more.
    n = workers or min(2, default_workers())
    log.info("evaluating new checkpoints of %s on %d tasks with %d workers", run_dir, tasks, n)
    watch_and_evaluate(run_dir, tasks, n, stop, poll_s, every_env_steps=every_env_steps)
    return 0
