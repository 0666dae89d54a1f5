"""Develop the privileged avoider on development seeds; never on calibration or validation seeds.

MPLBACKEND=Agg python launch/science/avoider_dev.py N_OBSTACLES N_TASKS [FIRST_SEED [PARAMS]]

Plays N_TASKS tasks of seeds FIRST_SEED.. (default 5,100,001: past the calibration seeds the
sweep scores, `launch/science/calibrate_dense.py`) with N_OBSTACLES obstacles (60 % robot-aware)
and `AvoiderParams(**PARAMS)` (a Python dict literal, e.g. "{'margin_m': 0.25}"). One line per
task; at each collision, what the planner believed in its last 8 steps (speed, the chosen
candidate's predicted hit step, how many candidates stayed clear, the chosen one's least
clearance). The last line: outcome counts and the cost of planning and of the env per step.
The four settings in `AvoiderParams`' docstring were compared with
`avoider_dev.py 40 24 5100001 "{...}"`, two at a time, one core each (`taskset`).
"""

import ast
import math
import os
import sys
import time


def main(argv: list[str]) -> int:
    os.environ.setdefault("MPLBACKEND", "Agg")
    import numpy as np
    import torch

    from dclpp_dist.config import load_config
    from dclpp_dist.evaluation.evaluate import AvoiderAgent
    from dclpp_dist.sim.avoider import Avoider, AvoiderParams, candidates, score_candidates
    from dclpp_dist.sim.env import NavEnv, seeded_tasks
    from dclpp_dist.sim.geometry import Rectangle, clearance_xy

    torch.set_num_threads(1)
    n, n_tasks = int(argv[0]), int(argv[1])
    first = int(argv[2]) if len(argv) > 2 else 5_100_001
    kw = ast.literal_eval(argv[3]) if len(argv) > 3 else {}
    cfg = load_config(
        [],
        [f"scenario.n_obstacles={n}", f"scenario.n_obstacles_consider_robot={round(0.6 * n)}"],
    ).checked()
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    agent = AvoiderAgent(env, Avoider(AvoiderParams(**kw)))
    params = agent.avoider.params
    horizon = int(round(params.horizon_s / cfg.scenario.step_time_s))
    k_aware = cfg.scenario.n_obstacles_consider_robot
    counts = {"success": 0, "collision": 0, "other": 0}
    t_plan = t_env = 0.0
    steps = 0
    for task in seeded_tasks(first, n_tasks, cfg.scenario.speed_limits_mps):
        td = env.reset_task(task)
        beliefs = []
        while True:
            robot, obstacles = agent.views()
            t0 = time.perf_counter()
            v, w = candidates(robot, params)
            scored = score_candidates(robot, obstacles, v, w, params)
            best = int(np.argmax(scored["score"]))
            action = agent.avoider.act(robot, obstacles)
            t1 = time.perf_counter()
            beliefs.append(
                (
                    round(robot.velocity[0], 2),
                    int(scored["hit_step"][best]),
                    int((scored["hit_step"] > horizon).sum()),
                    round(float(scored["min_clearance_m"][best]), 2),
                )
            )
            td.set("action", torch.as_tensor(action))
            nxt = env.step(td)["next"]
            t_plan += t1 - t0
            t_env += time.perf_counter() - t1
            steps += 1
            if bool(nxt["done"]):
                break
            td = nxt.select("points", "state").clone(recurse=False)
        summary = env.episode_summary()
        kind = "success" if summary["arrived"] else "collision" if summary["collided"] else "other"
        counts[kind] += 1
        head = f"seed {task.seed} L={task.speed_limit_mps}"
        if kind != "collision":
            print(f"{head}: {kind} in {summary['steps']} steps", flush=True)
            continue
        robot, obstacles = agent.views()
        x, y, yaw = robot.pose
        rx, ry = obstacles.centres[:, 0] - x, obstacles.centres[:, 1] - y
        c, s = math.cos(yaw), math.sin(yaw)
        footprint = Rectangle(robot.half_length_m, robot.half_width_m)
        clear = clearance_xy(c * rx + s * ry, -s * rx + c * ry, footprint) - obstacles.radii
        j = int(np.argmin(clear))
        speed = float(np.hypot(*obstacles.velocities[j]))
        print(
            f"{head} step {summary['steps']}: hit obstacle {j} "
            f"({'aware' if j < k_aware else 'blind'}) speed {speed:.2f} m/s "
            f"r {obstacles.radii[j]:.2f}; robot v {robot.velocity[0]:.2f}; last 8 (v, hit step, "
            f"clear candidates, least clearance): {beliefs[-8:]}",
            flush=True,
        )
    print(
        counts,
        f"plan {1e3 * t_plan / steps:.1f} ms/step, env {1e3 * t_env / steps:.1f} ms/step, "
        f"{steps} steps",
    )
    return 0


if __name__ == "__main__":
    if len(sys.argv) < 3:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1:]))
