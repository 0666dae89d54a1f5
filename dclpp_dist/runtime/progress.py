"""What a user sees on a long run: the progress line (elapsed, rates, ETAs) and the status
figures logged, through the same TorchRL logger as the losses, for TensorBoard and the CSV logs.

    print(progress_line(node.status_fields(), target_env_steps, ratio, elapsed_s, since))
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

RUN_SCALARS = (
    "transitions_per_s",
    "updates_per_s",
    "success_rate_recent",
    "utd_ratio",
    "utd_lag_updates",
    "policy_lag_mean",
    "transitions_lost",
    "messages_rejected",
    "actors_alive",
    "replay_size",
    "episodes",
)
"""Learner status fields logged as `run/<name>` against env steps (transitions_per_s is the
env steps/s of all actors together)."""


def duration(seconds: float) -> str:
    """`42s`, `7m05s`, `3h02m`; `?` when unknown (no rate yet)."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def eta_s(done: float, target: float, done_at_start: float, elapsed_s: float) -> float:
    """Seconds left at this incarnation's mean rate; inf before any progress, 0 when done."""
    if done >= target:
        return 0.0
    rate = (done - done_at_start) / elapsed_s if elapsed_s > 0 else 0.0
    return (target - done) / rate if rate > 0 else math.inf


@dataclass(frozen=True)
class Start:
    """Counters when this process started (a resumed run's ETA uses only its own progress)."""

    env_steps: int
    updates: int


def progress_line(
    f: dict[str, Any],
    target_env_steps: int,
    utd_ratio: float,
    elapsed_s: float,
    start: Start,
    policy_mode: str,
) -> str:
    """One line: elapsed, env steps and updates with their rates, the run's one ETA, then the
    run's health. The run ends when both counters reach their targets, so its ETA is the later
    of the two, named by the counter that sets it (the other one is then waiting for it)."""
    target_updates = int(utd_ratio * target_env_steps)
    steps, updates = f["env_steps"], f["updates"]
    steps_rate = (steps - start.env_steps) / elapsed_s if elapsed_s > 0 else 0.0
    updates_rate = (updates - start.updates) / elapsed_s if elapsed_s > 0 else 0.0
    steps_eta = eta_s(steps, target_env_steps, start.env_steps, elapsed_s)
    updates_eta = eta_s(updates, target_updates, start.updates, elapsed_s)
    bound_by = "updates" if updates_eta > steps_eta else "env steps"
    return (
        f"[{duration(elapsed_s):>7}] env_steps {steps}/{target_env_steps} "
        f"({100 * steps / max(target_env_steps, 1):.1f}%, {steps_rate:.1f}/s)  "
        f"updates {updates}/{target_updates} ({updates_rate:.1f}/s)  "
        f"ETA {duration(max(steps_eta, updates_eta))} (set by {bound_by})  "
        f"episodes {f['episodes']}  success {100 * f['success_rate_recent']:.0f}%  "
        f"utd {f['utd_ratio']:.2f}  lag {f['policy_lag_mean']:.1f}  "
        f"actors {f['actors_alive']}  lost {f['transitions_lost']}  "
        f"rejected {f['messages_rejected']}  {policy_mode}"
    )


def log_run_scalars(logger, f: dict[str, Any]) -> None:
    """The status figures that matter for training, against env steps."""
    for name in RUN_SCALARS:
        value = f.get(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            logger.log_scalar(f"run/{name}", float(value), step=int(f["env_steps"]))
