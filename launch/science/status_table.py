"""Print results/README.md's "What was run" table from the collected run directories.

python launch/science/status_table.py results/e3_s1 results/b0_s1 results/b0floor_s1
"""

import json
import sys
from pathlib import Path

from dclpp_dist.evaluation.runs import load_run


def row(run_dir: Path) -> str:
    info = json.loads((run_dir / "run_info.json").read_text())
    run = load_run(run_dir)
    curve = ", ".join(f"{s:.0f} % at {n // 1000}k" for n, s in run.success_curve()) or "—"
    outcome = run.verdict.describe() or "—"
    diagnostics = "; ".join(run.verdict.diagnostics()) or "—"
    wall = info["wall_time_s"]
    return (
        f"| `{run_dir.name}` | {run.label} | {info['run_seed']} | {info['status']} | "
        f"{info['env_steps']:,} | {'?' if wall is None else f'{wall / 3600:.2f} h'} | "
        f"{curve} | {outcome} | {diagnostics} |"
    )


if __name__ == "__main__":
    print(
        "| run | arm | seed | status (newest checkpoint) | env steps | wall | success on the "
        "100 tasks | outcome († only for a lasting fall of 30+ points) | diagnostics |"
    )
    print("|---|---|---:|---|---:|---:|---|---|---|")
    for d in sys.argv[1:]:
        print(row(Path(d)))
