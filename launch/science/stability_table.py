"""The default profile's stability table (issue "Training works out of the box", item 2).

python launch/science/stability_table.py [--json OUT] RUN_DIR...

Each RUN_DIR is a `train --serial` run (a science run directory or a collected bundle). A run
passes when it reached its `run.env_steps` target, its run log records no stop ("failed" event),
and every health file beside its checkpoints is finite with no non-finite optimiser element. The
learner checks its optimiser state every 100 updates and Adam's state never returns from inf, so
a run that reached its target without a stop never held a non-finite value at a check.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Any

HEALTH = re.compile(r"^step_(\d+)\.health\.json$")
CHECKPOINT = re.compile(r"^step_(\d+)\.(pt|health\.json)$")


def _events(run_dir: Path) -> list[dict[str, Any]]:
    path = run_dir / "run_log.jsonl"
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue  # a torn last line after a kill
    return out


def run_row(run_dir: Path) -> dict[str, Any]:
    """One run's stability facts; raises SystemExit with one line for a non-run directory."""
    config_path = run_dir / "config.json"
    if not config_path.is_file():
        raise SystemExit(f"stability_table: {run_dir} holds no config.json (not a run directory)")
    cfg = json.loads(config_path.read_text())
    ckpt_dir = run_dir / "checkpoints"
    names = sorted(p.name for p in ckpt_dir.iterdir()) if ckpt_dir.is_dir() else []
    steps = [int(m.group(1)) for n in names if (m := CHECKPOINT.match(n))]
    events = _events(run_dir)
    logged = [int(e["env_steps"]) for e in events if isinstance(e.get("env_steps"), int)]
    reached = max(steps + logged, default=0)
    stops = [e for e in events if e.get("event") == "failed"]
    health_files, bad_health, largest_second_moment = 0, [], 0.0
    critic_alpha = None
    for name in names:
        m = HEALTH.match(name)
        if not m:
            continue
        health_files += 1
        doc = json.loads((ckpt_dir / name).read_text())
        values = {k: float(v) for k, v in doc.items() if isinstance(v, (int, float))}
        nonfinite = [k for k, v in values.items() if not math.isfinite(v)]
        counted = [k for k, v in values.items() if "nonfinite" in k and v > 0]
        if nonfinite or counted:
            bad_health.append(f"{int(m.group(1))}: {', '.join(sorted(set(nonfinite + counted)))}")
        largest_second_moment = max(largest_second_moment, values.get("critic_exp_avg_sq_max", 0.0))
        critic_alpha = values.get("critic_alpha", critic_alpha)
    target = int(cfg["run"]["env_steps"])
    passed = reached >= target and not stops and not bad_health and health_files > 0
    return {
        "run": run_dir.name,
        "variant": cfg["observation"]["variant"],
        "seed": int(cfg["run"]["seed"]),
        "reciprocal_floor_m": float(cfg["model"]["reciprocal_floor_m"]),
        "env_steps_target": target,
        "env_steps_reached": reached,
        "stops": [str(e.get("reason")) for e in stops],
        "health_files": health_files,
        "health_not_finite": bad_health,
        "critic_exp_avg_sq_max": largest_second_moment,
        "critic_alpha_last": critic_alpha,
        "passed": passed,
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| run | variant | seed | floor (m) | env steps | stops | health files (non-finite) "
        "| largest critic Adam v | critic α at the end | passed |",
        "|---|---|---:|---:|---:|---|---|---:|---:|---|",
    ]
    for r in rows:
        alpha = "—" if r["critic_alpha_last"] is None else f"{r['critic_alpha_last']:+.4f}"
        lines.append(
            f"| `{r['run']}` | {r['variant']} | {r['seed']} | {r['reciprocal_floor_m']:g} | "
            f"{r['env_steps_reached']:,} / {r['env_steps_target']:,} | "
            f"{'; '.join(r['stops']) or 'none'} | {r['health_files']} "
            f"({'; '.join(r['health_not_finite']) or 'none'}) | "
            f"{r['critic_exp_avg_sq_max']:.3g} | {alpha} | {'yes' if r['passed'] else 'NO'} |"
        )
    n_pass = sum(r["passed"] for r in rows)
    lines.append("")
    lines.append(f"{n_pass} of {len(rows)} runs passed.")
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--json", type=Path, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    rows = [run_row(d) for d in args.run_dirs]
    sys.stdout.write(markdown(rows))
    if args.json is not None:
        args.json.write_text(json.dumps({"runs": rows}, indent=1) + "\n")
    return 0 if all(r["passed"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
