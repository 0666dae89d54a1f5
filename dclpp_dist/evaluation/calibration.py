"""Scenario calibration by non-learned controllers only (issue 24 item 1).

A sweep point is an obstacle count n (the robot-aware share kept, n_aware = round(share n)) and
optionally a minimum start-goal distance. Each point is played by blind PID and the privileged
avoider on calibration task seeds (`env.seeded_tasks` from `CALIBRATION_FIRST_SEED`), disjoint
from the 100 validation seeds, so no learned result ever tunes the scenario. The rule:

    among the points with PID success <= pid_max, the one with the highest avoider success;
    ties go to the smallest obstacle count (then the shortest minimum distance).

No point meets the PID rule: none is chosen. `avoider_high` says whether the chosen point keeps
the avoider at or above `avoider_min` (the issue's "if no setting keeps the avoider high, say
so").

    rows = [sweep_row(point, {"pid": pid_summaries, "avoider": avoider_summaries}, layouts)]
    choice = pick_setting(rows, pid_max=0.30)    # the chosen row, or None
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dclpp_dist.evaluation.statistics import wilson_interval

AWARE_SHARE = 0.6
"""Robot-aware share of the obstacles: the paper's 12 of 20."""


@dataclass(frozen=True)
class SweepPoint:
    """One scenario setting of the sweep."""

    n_obstacles: int
    aware_share: float = AWARE_SHARE
    min_start_goal_distance_m: float | None = None
    """None keeps the base scenario's."""

    @property
    def n_aware(self) -> int:
        return int(round(self.aware_share * self.n_obstacles))

    def overrides(self) -> list[str]:
        """`--set` style overrides of the base scenario."""
        out = [
            f"scenario.n_obstacles={self.n_obstacles}",
            f"scenario.n_obstacles_consider_robot={self.n_aware}",
        ]
        if self.min_start_goal_distance_m is not None:
            out.append(f"scenario.min_start_goal_distance_m={self.min_start_goal_distance_m}")
        return out


def rate_block(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Success and collision counts, rates and the success rate's 95 % Wilson interval."""
    n = len(summaries)
    success = sum(bool(s["arrived"]) for s in summaries)
    collision = sum(bool(s["collided"]) for s in summaries)
    lo, hi = wilson_interval(success, n) if n else (math.nan, math.nan)
    return {
        "n_tasks": n,
        "success": success,
        "collision": collision,
        "success_rate": success / n if n else math.nan,
        "collision_rate": collision / n if n else math.nan,
        "success_wilson95": [lo, hi],
    }


def trip_lengths(layouts: Sequence[Any]) -> dict[str, float]:
    """Start-goal distance [m] distribution of the layouts: mean, quartiles, share under 5 m."""
    d = np.array([math.dist(lay.start[:2], lay.goal) for lay in layouts], dtype=np.float64)
    if not len(d):
        return {}
    q25, q50, q75 = np.percentile(d, [25, 50, 75])
    return {
        "mean_m": float(d.mean()),
        "q25_m": float(q25),
        "median_m": float(q50),
        "q75_m": float(q75),
        "share_under_5m": float(np.mean(d < 5.0)),
    }


def layout_density(world_size_m: float, layouts: Sequence[Any]) -> dict[str, float]:
    """Mean area fraction and mean free path [m] over the layouts' initial obstacle fields."""
    from dclpp_dist.sim.density import field_density

    per = [field_density(world_size_m, [o.vertices for o in lay.obstacles]) for lay in layouts]
    return {
        "area_fraction": float(np.mean([p["area_fraction"] for p in per])),
        "mean_free_path_m": float(np.mean([p["mean_free_path_m"] for p in per])),
    }


def sweep_row(
    point: SweepPoint,
    by_agent: dict[str, Sequence[dict[str, Any]]],
    layouts: Sequence[Any],
    world_size_m: float = 20.0,
) -> dict[str, Any]:
    """One table row: the point, each agent's rate block, density and trip lengths."""
    return {
        "n_obstacles": point.n_obstacles,
        "n_obstacles_consider_robot": point.n_aware,
        "min_start_goal_distance_m": point.min_start_goal_distance_m,
        "agents": {name: rate_block(s) for name, s in by_agent.items()},
        "density": layout_density(world_size_m, layouts),
        "trip_length": trip_lengths(layouts),
    }


def pick_setting(
    rows: Sequence[dict[str, Any]], pid_max: float = 0.30, avoider_min: float = 0.8
) -> dict[str, Any] | None:
    """The module docstring's rule: the chosen row with `avoider_high` added, or None."""
    admissible = [r for r in rows if r["agents"]["pid"]["success_rate"] <= pid_max]
    if not admissible:
        return None

    def key(r: dict[str, Any]) -> tuple[float, int, float]:
        d = r["min_start_goal_distance_m"]
        return (-r["agents"]["avoider"]["success_rate"], r["n_obstacles"], d or 0.0)

    best = min(admissible, key=key)
    return {**best, "avoider_high": best["agents"]["avoider"]["success_rate"] >= avoider_min}


def format_table(rows: Sequence[dict[str, Any]]) -> str:
    """The sweep as a fixed-width text table, one line per point."""
    lines = [
        f"{'n':>3} {'aware':>5} {'min_d':>5} {'tasks':>5}  {'PID succ':>8} {'PID coll':>8}"
        f"  {'avoid succ':>10} {'avoid coll':>10}  {'area %':>6} {'mfp m':>6} {'trip med m':>10}"
    ]
    for r in rows:
        pid, av = r["agents"]["pid"], r["agents"]["avoider"]
        d = r["min_start_goal_distance_m"]
        lines.append(
            f"{r['n_obstacles']:>3} {r['n_obstacles_consider_robot']:>5} "
            f"{'-' if d is None else f'{d:g}':>5} {pid['n_tasks']:>5}  "
            f"{100 * pid['success_rate']:>7.0f}% {100 * pid['collision_rate']:>7.0f}%  "
            f"{100 * av['success_rate']:>9.0f}% {100 * av['collision_rate']:>9.0f}%  "
            f"{100 * r['density']['area_fraction']:>6.1f} {r['density']['mean_free_path_m']:>6.1f} "
            f"{r['trip_length'].get('median_m', math.nan):>10.1f}"
        )
    return "\n".join(lines)


__all__ = [
    "AWARE_SHARE",
    "SweepPoint",
    "format_table",
    "layout_density",
    "pick_setting",
    "rate_block",
    "sweep_row",
    "trip_lengths",
]
