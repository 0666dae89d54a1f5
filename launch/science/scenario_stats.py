"""Density, mean free path and trip lengths of a scenario's 100 validation layouts (no sim).

MPLBACKEND=Agg python launch/science/scenario_stats.py [--config FILE] [--set KEY=VALUE]

Prints one JSON object: the scenario's obstacle counts and minimum start-goal distance, the
mean area fraction and mean free path (`sim.density.scenario_density`) and the start-goal
distance distribution (`evaluation.calibration.trip_lengths`) over the validation tasks, the
same layouts training runs are evaluated on.
"""

from __future__ import annotations

import argparse
import json
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", action="append", default=[], metavar="FILE")
    parser.add_argument("--set", action="append", default=[], dest="overrides", metavar="K=V")
    args = parser.parse_args(argv)

    from dclpp_dist.config import load_config
    from dclpp_dist.evaluation.calibration import trip_lengths
    from dclpp_dist.sim.density import scenario_density
    from dclpp_dist.sim.env import sample_task, validation_tasks

    s = load_config(args.config, args.overrides).checked().scenario
    layouts = [sample_task(s, task) for task in validation_tasks()]
    out = {
        "n_obstacles": s.n_obstacles,
        "n_obstacles_consider_robot": s.n_obstacles_consider_robot,
        "min_start_goal_distance_m": s.min_start_goal_distance_m,
        "density": scenario_density(s),
        "trip_length": trip_lengths(layouts),
    }
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
