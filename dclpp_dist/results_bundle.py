"""A run's small outputs, for committing: config, provenance, evaluations, health, logs, policy.

`collect_run(run_dir, out_dir)` copies what a results table needs and leaves out what is large
(the replay buffer, full checkpoints with optimiser state):

    out_dir/config.json, run_log.jsonl        as the run wrote them
    out_dir/run_info.json                     status, env steps, wall time, commits, machine
    out_dir/checkpoints/step_N.eval.json/.csv every evaluation (`dclpp-dist evaluate`)
    out_dir/checkpoints/step_N.health.json    optimiser health at every checkpoint
    out_dir/checkpoints/step_F.pt             the final checkpoint's policy only (a few hundred
                                              KB), loadable by `evaluate` and `render`
    out_dir/logs/...                          the learner's CSV scalars

so that `dclpp-dist report out_dir` reads it like the run directory itself.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from dclpp_dist.checkpoint import CHECKPOINT_DIR, latest_checkpoint, load_checkpoint, save_checkpoint
from dclpp_dist.errors import UserError

POLICY_KEYS = ("policy", "policy_version", "motion_lambda", "variant", "config", "episodes",
               "counters", "health")
"""What the policy-only checkpoint keeps; `learner` (networks, optimisers) becomes empty."""
SMALL_SUFFIXES = (".eval.json", ".eval.csv", ".health.json")


def read_run_log(run_dir: Path) -> list[dict[str, Any]]:
    path = Path(run_dir) / "run_log.jsonl"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def run_info(run_dir: Path, final: dict[str, Any]) -> dict[str, Any]:
    """Status and provenance of a run from its final checkpoint and `run_log.jsonl`."""
    cfg = final["config"]
    counters = final.get("counters", {})
    target = int(cfg["run"]["env_steps"])
    steps = int(final["env_steps"])
    log = read_run_log(run_dir)
    failed = [e for e in log if e.get("event") == "failed"]
    status = ("finished" if steps >= target
              else "failed: " + str(failed[-1].get("reason")) if failed
              else f"stopped at {steps} of {target} env steps")
    return {
        "run_dir": str(Path(run_dir).resolve()), "variant": final["variant"],
        "run_seed": int(cfg["run"]["seed"]), "status": status, "env_steps": steps,
        "env_steps_exact": int(counters.get("env_steps", steps)),
        "target_env_steps": target, "updates": int(final["learner"].get("updates", 0)),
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
    if newest is None:
        raise UserError(f"{run_dir}: no checkpoints to collect")
    if out_dir.resolve() == run_dir.resolve():
        raise UserError(f"--out {out_dir} is the run directory itself")
    final = load_checkpoint(newest)
    out_ckpt = out_dir / CHECKPOINT_DIR
    out_ckpt.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "run_log.jsonl"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, out_dir / name)
    for p in sorted((run_dir / CHECKPOINT_DIR).iterdir()):
        if p.name.endswith(SMALL_SUFFIXES):
            shutil.copy2(p, out_ckpt / p.name)
    for old in out_ckpt.glob("step_*.pt"):
        old.unlink()  # only the newest policy is kept
    policy_only = {k: final[k] for k in POLICY_KEYS if k in final}
    policy_only["learner"] = {"policy_only": True, "updates": final["learner"].get("updates", 0)}
    save_checkpoint(out_dir, int(final["env_steps"]), policy_only)
    logs = run_dir / "logs"
    if logs.is_dir():
        shutil.rmtree(out_dir / "logs", ignore_errors=True)
        shutil.copytree(logs, out_dir / "logs", ignore=shutil.ignore_patterns("*.pt", "events.*"))
    info = run_info(run_dir, final)
    (out_dir / "run_info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")
    return info
