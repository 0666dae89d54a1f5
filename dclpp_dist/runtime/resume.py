"""Restoring a learner from its run directory: the newest checkpoint that loads, and the replay
rows it vouches for (`learning.snapshot`)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.learning.checkpoint import list_checkpoints, newest_good_checkpoint
from dclpp_dist.learning.snapshot import REPLAY_DIR

log = logging.getLogger("dclpp.resume")

__all__ = ["REPLAY_DIR", "check_fresh_run_dir", "restore_learner", "resume_config"]


def check_fresh_run_dir(run_dir: Path) -> None:
    """A UserError if `run_dir` already holds a run (so that it is never overwritten by accident)."""
    if list_checkpoints(run_dir):
        raise UserError(
            f"{run_dir} already holds checkpoints of a run: continue it with "
            f"--resume {run_dir}, or choose another --run-dir"
        )


def resume_config(run_dir: Path) -> dict[str, Any]:
    """The config dict stored in the newest checkpoint of `run_dir` that loads (UserError if
    none; `restore_learner` warns about the ones skipped)."""
    if not Path(run_dir).is_dir():
        raise UserError(f"--resume {run_dir}: no such run directory")
    from dclpp_dist.config import without_retired_keys

    return without_retired_keys(newest_good_checkpoint(run_dir)[1]["config"])


def restore_learner(run_dir: Path, cfg: Config, learner, replay) -> dict[str, Any]:
    """Load the newest checkpoint that loads into `learner` and its replay rows into `replay`.

    Returns the checkpoint's counters (env steps, episodes, warm-start progress, losses seen).
    """
    from dclpp_dist.learning.snapshot import load_snapshot

    path, data = load_snapshot(Path(run_dir), replay, cfg.observation.variant)
    learner.load_state_dict(data["learner"])
    counters = dict(data.get("counters", {}))
    counters.setdefault("env_steps", int(data["env_steps"]))
    log.info("restored %d transitions of replay from %s", len(replay), REPLAY_DIR)
    log.info(
        "resumed from %s: %d env steps, %d updates",
        path.name,
        counters["env_steps"],
        learner.updates,
    )
    return counters
