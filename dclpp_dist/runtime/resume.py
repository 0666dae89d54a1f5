"""Restoring a learner from its run directory: newest checkpoint, then the replay snapshot."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.learning.checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint

log = logging.getLogger("dclpp.resume")

REPLAY_DIR = "replay"


def check_fresh_run_dir(run_dir: Path) -> None:
    """A UserError if `run_dir` already holds a run (so that it is never overwritten by accident)."""
    if list_checkpoints(run_dir):
        raise UserError(
            f"{run_dir} already holds checkpoints of a run: continue it with "
            f"--resume {run_dir}, or choose another --run-dir"
        )


def resume_config(run_dir: Path) -> dict[str, Any]:
    """The config dict stored in the newest checkpoint of `run_dir` (UserError if none)."""
    if not Path(run_dir).is_dir():
        raise UserError(f"--resume {run_dir}: no such run directory")
    path = latest_checkpoint(run_dir)
    if path is None:
        raise UserError(f"--resume {run_dir}: the run directory has no checkpoint yet")
    from dclpp_dist.config import without_retired_keys

    return without_retired_keys(load_checkpoint(path)["config"])


def restore_learner(run_dir: Path, cfg: Config, learner, replay) -> dict[str, Any]:
    """Load the newest checkpoint into `learner` and the replay snapshot into `replay`.

    Returns the checkpoint's counters (env steps, episodes, warm-start progress, losses seen).
    """
    from dclpp_dist.learning.replay import load_replay

    path = latest_checkpoint(run_dir)
    if path is None:
        raise UserError(f"--resume {run_dir}: the run directory has no checkpoint yet")
    data = load_checkpoint(path, expected_variant=cfg.observation.variant)
    learner.load_state_dict(data["learner"])
    counters = dict(data.get("counters", {}))
    counters.setdefault("env_steps", int(data["env_steps"]))
    replay_dir = Path(run_dir) / REPLAY_DIR
    try:
        load_replay(replay, replay_dir)
        log.info("restored %d transitions of replay from %s", len(replay), replay_dir)
    except FileNotFoundError:
        log.warning("no replay snapshot in %s: resuming with an empty replay buffer", replay_dir)
    log.info(
        "resumed from %s: %d env steps, %d updates",
        path.name,
        counters["env_steps"],
        learner.updates,
    )
    return counters
