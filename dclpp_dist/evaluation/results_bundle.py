"""A run's small outputs, for committing: config, provenance, evaluations, health, logs, policy.

`collect_run(run_dir, out_dir)` copies what a results table needs and leaves out what is large
(the replay buffer, full checkpoints with optimiser state):

    out_dir/config.json, run_log.jsonl        as the run wrote them
    out_dir/run_info.json                     status (finished, stopped, failed, or running
                                              while a learner holds the run directory), env
                                              steps, wall time, commits, machine
    out_dir/checkpoints/step_N.eval.json/.csv every evaluation (`dclpp-dist evaluate`)
    out_dir/checkpoints/step_N.health.json    optimiser health at every checkpoint
    out_dir/checkpoints/step_F.pt             the final checkpoint's policy only (a few hundred
                                              KB), loadable by `evaluate` and `render`
    out_dir/logs/...                          the learner's CSV scalars

so that `dclpp-dist report out_dir` reads it like the run directory itself. A run that stopped
before its first checkpoint (a non-finite stop in the warm start) is collected too: its config,
run log, logs and a `run_info.json` from the log, so that every run started can be reported.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

from dclpp_dist.errors import UserError
from dclpp_dist.learning.checkpoint import (
    CHECKPOINT_DIR,
    latest_checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from dclpp_dist.runtime.run_lock import lock_holder
from dclpp_dist.runtime.run_log import logged_env_steps, non_finite_stop, read_run_log

POLICY_KEYS = (
    "policy",
    "policy_version",
    "motion_lambda",
    "variant",
    "config",
    "episodes",
    "counters",
    "health",
)
"""What the policy-only checkpoint keeps; `learner` (networks, optimisers) becomes empty."""
# Every evaluation (100 tasks, or `.eval.Ntasks.*` on fewer) and every health file.
SMALL_FILE = re.compile(r"^step_\d+\.(eval(\.\d+tasks)?\.(json|csv)|health\.json)$")


def policy_only(checkpoint: dict[str, Any]) -> dict[str, Any]:
    """The payload of a policy-only copy of a loaded checkpoint (`save_checkpoint` adds the
    format fields): what `evaluate` and `render` need, without networks' optimiser state."""
    kept = {k: checkpoint[k] for k in POLICY_KEYS if k in checkpoint}
    kept["learner"] = {"policy_only": True, "updates": checkpoint["learner"].get("updates", 0)}
    return kept


def run_info(run_dir: Path, final: dict[str, Any]) -> dict[str, Any]:
    """Status and provenance of a run from its final checkpoint and `run_log.jsonl`."""
    cfg = final["config"]
    counters = final.get("counters", {})
    target = int(cfg["run"]["env_steps"])
    steps = int(final["env_steps"])
    log = read_run_log(run_dir)
    stop = non_finite_stop(log)
    # A run collected while its learner trains is not "stopped": say who still trains it, so
    # that a committed run_info.json never reads as a run that ended short of its target.
    holder = lock_holder(run_dir) if steps < target else None
    status = (
        "finished"
        if steps >= target
        else f"failed: {stop[1]}"
        if stop is not None
        else f"running ({holder}): at {steps} of {target} env steps"
        if holder is not None
        else f"stopped at {steps} of {target} env steps"
    )
    return {
        "run_dir": str(Path(run_dir).resolve()),
        "variant": final["variant"],
        "run_seed": int(cfg["run"]["seed"]),
        "status": status,
        "env_steps": steps,
        "env_steps_exact": int(counters.get("env_steps", steps)),
        "target_env_steps": target,
        "updates": int(final["learner"].get("updates", 0)),
        "episodes": int(final.get("episodes", 0)),
        "wall_time_s": counters.get("wall_time_s"),
        "sessions": sum(1 for e in log if e.get("event") == "start"),
        "commits": sorted({e["commit"] for e in log if "commit" in e}),
        "machines": sorted({f"{e.get('host')} ({e.get('machine')})" for e in log}),
        "package_version": final.get("package_version"),
        "health": final.get("health"),
    }


def collect_run(run_dir: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """Copy `run_dir`'s small outputs into `out_dir` (replacing older copies); returns run_info."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    newest = latest_checkpoint(run_dir)
    log = read_run_log(run_dir)
    if newest is None and not log:
        raise UserError(f"{run_dir}: no checkpoints and no run log to collect")
    if out_dir.resolve() == run_dir.resolve():
        raise UserError(f"--out {out_dir} is the run directory itself")
    out_dir.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "run_log.jsonl"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, out_dir / name)
    if newest is None:
        _copy_logs(run_dir, out_dir)
        info = run_info_without_checkpoint(run_dir, log)
        (out_dir / "run_info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
        return info
    final = load_checkpoint(newest)
    out_ckpt = out_dir / CHECKPOINT_DIR
    out_ckpt.mkdir(parents=True, exist_ok=True)
    for p in sorted((run_dir / CHECKPOINT_DIR).iterdir()):
        if SMALL_FILE.match(p.name):
            shutil.copy2(p, out_ckpt / p.name)
    for old in out_ckpt.glob("step_*.pt"):
        old.unlink()  # only the newest policy is kept
    save_checkpoint(out_dir, int(final["env_steps"]), policy_only(final))
    _copy_logs(run_dir, out_dir)
    info = run_info(run_dir, final)
    (out_dir / "run_info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
    return info


def _copy_logs(run_dir: Path, out_dir: Path) -> None:
    logs = run_dir / "logs"
    if logs.is_dir():
        shutil.rmtree(out_dir / "logs", ignore_errors=True)
        shutil.copytree(logs, out_dir / "logs", ignore=shutil.ignore_patterns("*.pt", "events.*"))


def run_info_without_checkpoint(run_dir: Path, log: list[dict[str, Any]]) -> dict[str, Any]:
    """`run_info` of a run that has no checkpoint, from its config and run log alone."""
    try:
        cfg = json.loads((Path(run_dir) / "config.json").read_text())
    except (OSError, ValueError):
        cfg = {}
    target = cfg.get("run", {}).get("env_steps")
    steps = logged_env_steps(log) or 0
    stop = non_finite_stop(log)
    status = (
        f"failed: {stop[1]}"
        if stop is not None
        else f"stopped at {steps} of {target} env steps, before its first checkpoint"
    )
    return {
        "run_dir": str(Path(run_dir).resolve()),
        "variant": cfg.get("observation", {}).get("variant"),
        "run_seed": cfg.get("run", {}).get("seed"),
        "status": status,
        "env_steps": steps,
        "env_steps_exact": steps,
        "target_env_steps": target,
        "updates": max(
            (int(e["updates"]) for e in log if isinstance(e.get("updates"), int)), default=0
        ),
        "episodes": None,
        "wall_time_s": round(sum(float(e.get("wall_time_s") or 0.0) for e in log), 1),
        "sessions": sum(1 for e in log if e.get("event") == "start"),
        "commits": sorted({e["commit"] for e in log if "commit" in e}),
        "machines": sorted({f"{e.get('host')} ({e.get('machine')})" for e in log}),
        "package_version": next(
            (e.get("package_version") for e in reversed(log) if e.get("package_version")), None
        ),
        "health": None,
    }
