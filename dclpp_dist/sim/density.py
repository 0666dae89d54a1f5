"""Obstacle density of a scenario, over the validation tasks' initial layouts.

Area fraction f = sum_i A_i / W^2 (overlaps counted twice; obstacles start apart). Mean free path
of a straight line through the obstacle field, by Cauchy-Crofton for convex obstacles placed at
random: lambda = pi (W^2 - sum_i A_i) / sum_i P_i, with A_i, P_i each obstacle's area and
perimeter and W the world side. It is the mean length a random line runs between obstacles, a
scale to compare with the LiDAR range and the robot's stopping distance. Obstacles move; this is
the field at the episode start.

    d = scenario_density(cfg.scenario)   # {"area_fraction": 0.02, "mean_free_path_m": ...}
"""

from __future__ import annotations

import math

import numpy as np

from dclpp_dist.config import ScenarioConfig


def polygon_area_perimeter(vertices: np.ndarray) -> tuple[float, float]:
    """Area (shoelace) and perimeter of a simple polygon given by (K, 2) vertices in order."""
    v = np.asarray(vertices, dtype=np.float64)
    x, y = v[:, 0], v[:, 1]
    area = 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))
    perimeter = float(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1).sum())
    return area, perimeter


def field_density(world_size_m: float, shapes: list[np.ndarray]) -> dict[str, float]:
    """Area fraction and mean free path [m] of one layout of obstacle outlines."""
    areas, perimeters = zip(*(polygon_area_perimeter(s) for s in shapes)) if shapes else ((), ())
    world = world_size_m**2
    total_area, total_perimeter = float(sum(areas)), float(sum(perimeters))
    free_path = (
        math.inf if total_perimeter == 0 else math.pi * (world - total_area) / total_perimeter
    )
    return {"area_fraction": total_area / world, "mean_free_path_m": free_path}


def scenario_density(scenario: ScenarioConfig, n_tasks: int = 100) -> dict[str, float]:
    """Mean area fraction and mean free path over the first `n_tasks` validation layouts."""
    from dclpp_dist.sim.env import sample_task, validation_tasks

    per_task = [
        field_density(
            scenario.world_size_m, [o.vertices for o in sample_task(scenario, task).obstacles]
        )
        for task in validation_tasks()[:n_tasks]
    ]
    return {
        "area_fraction": float(np.mean([d["area_fraction"] for d in per_task])),
        "mean_free_path_m": float(np.mean([d["mean_free_path_m"] for d in per_task])),
        "n_obstacles": scenario.n_obstacles,
        "world_size_m": scenario.world_size_m,
        "n_tasks": len(per_task),
    }
