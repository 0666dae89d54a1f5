"""Calibrate the dense scenario without learning (issue 24 item 1).

python launch/science/calibrate_dense.py [--counts 20,30,40,50,60] [--tasks 100]
    [--min-start-goal-m 8] [--workers N] [--config FILE] [--set KEY=VALUE] [--json OUT]
python launch/science/calibrate_dense.py --from-json A.json B.json [--json OUT]

For each obstacle count (robot-aware share 60 %, `--min-start-goal-m` values as a second axis),
blind PID and the privileged avoider play `--tasks` calibration tasks (seeds from
`CALIBRATION_FIRST_SEED` = 5000001, L taking 1/2/3 m/s in turn; never a validation seed). It
prints the sweep table and the choice of `dclpp_dist.evaluation.calibration.pick_setting`:
among the points with PID success <= --pid-max (30 %), the highest avoider success, ties to the
fewest obstacles. --json writes the rows, the choice and the command line. The base scenario is
the built-in one (the paper's) unless --config/--set change it. --from-json plays nothing: it
applies the rule to the rows of earlier sweeps together (same calibration seeds and task count).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--counts", default="20,30,40,50,60", help="obstacle counts, comma-separated"
    )
    parser.add_argument("--tasks", type=int, default=100, help="calibration tasks per point")
    parser.add_argument(
        "--min-start-goal-m",
        default="",
        help="minimum start-goal distances [m], comma-separated (default: the scenario's)",
    )
    parser.add_argument("--pid-max", type=float, default=0.30, help="PID success bound of the rule")
    parser.add_argument("--avoider-min", type=float, default=0.8, help="what counts as 'high'")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--config", action="append", default=[], metavar="FILE")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="K=V")
    parser.add_argument("--json", metavar="OUT", help="write the rows and the choice here")
    parser.add_argument(
        "--from-json", nargs="+", metavar="SWEEP", help="rule over these sweeps' rows; no play"
    )
    args = parser.parse_args(argv)

    from dclpp_dist.config import load_config
    from dclpp_dist.evaluation.calibration import SweepPoint, format_table, sweep_row
    from dclpp_dist.evaluation.evaluate import BASELINES, play_tasks
    from dclpp_dist.sim.env import CALIBRATION_FIRST_SEED, sample_task, seeded_tasks

    if args.from_json:
        rows, tasks_per_point = _merged_rows(args.from_json)
        return _report(args, argv, rows, tasks_per_point)
    distances: list[float | None] = list(_floats(args.min_start_goal_m)) or [None]
    points = [
        SweepPoint(int(n), min_start_goal_distance_m=d)
        for n in _floats(args.counts)
        for d in distances
    ]
    rows = []
    for point in points:
        cfg = load_config(args.config, [*args.overrides, *point.overrides()]).checked()
        tasks = seeded_tasks(CALIBRATION_FIRST_SEED, args.tasks, cfg.scenario.speed_limits_mps)
        started = time.monotonic()
        by_agent = {
            name: play_tasks(cfg, None, tasks, args.workers, label=BASELINES[name], baseline=name)
            for name in ("pid", "avoider")
        }
        layouts = [sample_task(cfg.scenario, t) for t in tasks]
        row = sweep_row(point, by_agent, layouts, cfg.scenario.world_size_m)
        row["wall_s"] = round(time.monotonic() - started, 1)
        rows.append(row)
        print(format_table([row]).splitlines()[-1], file=sys.stderr, flush=True)

    return _report(args, argv, rows, args.tasks)


def _merged_rows(paths: list[str]) -> tuple[list[dict], int]:
    """The rows of several sweep files, which must share their seeds and task count."""
    from dclpp_dist.errors import UserError
    from dclpp_dist.sim.env import CALIBRATION_FIRST_SEED

    rows, sizes = [], set()
    for path in paths:
        try:
            doc = json.loads(Path(path).read_text())
            sizes.add(int(doc["tasks_per_point"]))
            first, found = int(doc["first_seed"]), doc["rows"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise UserError(f"{path}: not a sweep file of this script ({exc})") from None
        if first != CALIBRATION_FIRST_SEED:
            raise UserError(f"{path}: first seed {first}, not {CALIBRATION_FIRST_SEED}")
        rows.extend(found)
    if len(sizes) != 1:
        raise UserError(f"the sweeps played different task counts per point: {sorted(sizes)}")
    return rows, sizes.pop()


def _report(args, argv, rows, tasks_per_point: int) -> int:
    """The table and the rule's choice over `rows`; --json writes them with the command line."""
    from dclpp_dist.evaluation.calibration import format_table, pick_setting
    from dclpp_dist.sim.env import CALIBRATION_FIRST_SEED

    choice = pick_setting(rows, args.pid_max, args.avoider_min)
    print(format_table(rows))
    if choice is None:
        print(f"no point has PID success <= {100 * args.pid_max:.0f} %: nothing chosen")
    else:
        d = choice["min_start_goal_distance_m"]
        print(
            f"chosen: {choice['n_obstacles']} obstacles ({choice['n_obstacles_consider_robot']} "
            f"robot-aware){'' if d is None else f', min start-goal {d:g} m'}; avoider "
            f"{'high' if choice['avoider_high'] else 'NOT high'} "
            f"(>= {100 * args.avoider_min:.0f} %: {choice['avoider_high']})"
        )
    if args.json:
        doc = {
            "command": " ".join(["launch/science/calibrate_dense.py", *(argv or sys.argv[1:])]),
            "first_seed": CALIBRATION_FIRST_SEED,
            "tasks_per_point": tasks_per_point,
            "rule": {"pid_max": args.pid_max, "avoider_min": args.avoider_min},
            "rows": rows,
            "choice": choice,
        }
        Path(args.json).write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    from dclpp_dist.errors import UserError

    try:
        sys.exit(main())
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
