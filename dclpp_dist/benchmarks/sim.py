"""`dclpp-dist bench sim`: NavEnv steps/s against the same scenario stepped through IR-SIM directly.

Three loops run the *same* work -- the same task seeds, the same random actions, hence the same
trajectories and episode ends -- in alternating blocks so that load from other processes hits
them alike: bare IR-SIM with its stock FMCW hit resolution, bare IR-SIM with NavEnv's vectorised
one, and NavEnv (noise, observation, reward, TorchRL). `ratio` is NavEnv's speed over stock bare
IR-SIM's: the median over blocks of the per-block ratio (each block is a paired, equal-work
comparison, so bursts of load from other processes drop out); `ratio_of_totals` is the plain
total-time ratio, and the `*_cpu_*` fields count this process's CPU seconds instead of wall
time. The process runs with one BLAS and one torch thread (OPENBLAS_NUM_THREADS=1 is set before
numpy loads; `bench sim` re-executes itself when numpy was already loaded with another setting).
"""

from __future__ import annotations

import os
import sys
import time

from dclpp_dist.cli_util import (
    add_config_flags,
    config_from_args,
    positive_int,
    print_json,
    variant_name,
)

_THREAD_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def register(benches) -> None:
    p = benches.add_parser("sim", help="environment steps/s vs bare IR-SIM (random actions)")
    p.add_argument(
        "--steps",
        type=positive_int,
        default=1000,
        help="steps per loop (bare stock, bare fast hits, NavEnv); default 1000",
    )
    p.add_argument(
        "--variant",
        type=variant_name,
        default=None,
        help="observation variant (default: the config's, b0)",
    )
    p.add_argument(
        "--blocks", type=positive_int, default=5, help="alternating measurement blocks (default 5)"
    )
    add_config_flags(p)
    p.set_defaults(handler=run)


def _single_thread_blas() -> None:
    if all(os.environ.get(v) == "1" for v in _THREAD_VARS):
        return
    loaded = "numpy" in sys.modules
    for v in _THREAD_VARS:
        os.environ[v] = "1"
    if loaded and sys.argv[1:3] == ["bench", "sim"]:
        # Too late for this process: start the same command again with the setting in place.
        os.execv(sys.executable, [sys.executable, "-m", "dclpp_dist", *sys.argv[1:]])
    if loaded:
        sys.stderr.write("bench sim: numpy was loaded before OPENBLAS_NUM_THREADS=1 was set\n")


def run(args) -> int:
    _single_thread_blas()
    import numpy as np
    import torch

    from dclpp_dist.sim import env as navenv
    from dclpp_dist.sim.reward import inside_world

    torch.set_num_threads(1)
    extra = [f"observation.variant={args.variant}"] if args.variant else []
    cfg = config_from_args(args, extra)
    s = cfg.scenario
    env = navenv.NavEnv(s, cfg.observation)
    world = env.world
    per_block = max(1, args.steps // args.blocks)

    def seeds(block: int):
        k = 0
        while True:
            yield navenv.training_task_seed(12345, block, k)
            k += 1

    def bare_block(block: int, fast: bool) -> tuple[float, int]:
        world.use_fast_hits(fast)
        rng = np.random.default_rng([7, block])
        tasks = seeds(block)
        layout = navenv.sample_task(s, navenv.task_for_seed(next(tasks)))
        t0, c0 = time.perf_counter(), time.process_time()
        world.load(layout)
        steps = episodes = 0
        for _ in range(per_block):
            v_t, w_t = navenv.velocity_targets(
                rng.uniform(-1.0, 1.0, 2).astype(np.float32), s.v_max_mps, s.omega_max_radps
            )
            v_now, w_now = world.robot_velocity
            world.step(
                navenv.accel_bounded(
                    v_t, v_now, layout.accel_v_mps2, s.step_time_s, 0.0, s.v_max_mps
                ),
                navenv.accel_bounded(
                    w_t,
                    w_now,
                    layout.accel_omega_radps2,
                    s.step_time_s,
                    -s.omega_max_radps,
                    s.omega_max_radps,
                ),
            )
            steps += 1
            x, y, _yaw = world.robot_pose
            if (
                world.collided
                or not inside_world(x, y, s.world_size_m)
                or steps >= s.max_steps
                or np.hypot(layout.goal[0] - x, layout.goal[1] - y) < s.goal_threshold_m
            ):
                episodes += 1
                steps = 0
                layout = navenv.sample_task(s, navenv.task_for_seed(next(tasks)))
                world.load(layout)
        world.use_fast_hits(True)
        return time.perf_counter() - t0, time.process_time() - c0, episodes

    def env_block(block: int) -> tuple[float, int]:
        rng = np.random.default_rng([7, block])
        tasks = seeds(block)
        t0, c0 = time.perf_counter(), time.process_time()
        td = env.reset_task(next(tasks))
        episodes = 0
        for _ in range(per_block):
            td.set("action", torch.from_numpy(rng.uniform(-1.0, 1.0, 2).astype(np.float32)))
            nxt = env.step(td)["next"]
            if bool(nxt["done"]):
                episodes += 1
                td = env.reset_task(next(tasks))
            else:
                td = nxt
        return time.perf_counter() - t0, time.process_time() - c0, episodes

    env_block(10_000)  # warm-up: imports, caches, first allocations
    loops = {
        "stock": lambda b: bare_block(b, False),
        "fast": lambda b: bare_block(b, True),
        "env": env_block,
    }
    wall = {k: [] for k in loops}
    cpu = {k: [] for k in loops}
    episodes = dict.fromkeys(loops, 0)
    for b in range(args.blocks):
        names = list(loops)
        for name in names[b % 3 :] + names[: b % 3]:  # rotate the order: no loop always goes first
            dt, dc, eps = loops[name](b)
            wall[name].append(dt)
            cpu[name].append(dc)
            episodes[name] += eps
    steps = per_block * args.blocks

    def rate(times):
        return round(steps / sum(times), 2)

    def paired(times, over):  # median over blocks of the per-block speed ratio (same work)
        return round(float(np.median(np.asarray(times[over]) / np.asarray(times["env"]))), 4)

    print_json(
        {
            "bench": "sim",
            "variant": cfg.observation.variant,
            "steps": steps,
            "blocks": args.blocks,
            "n_obstacles": s.n_obstacles,
            "lidar_beams": s.lidar_beams,
            "env_steps_per_s": rate(wall["env"]),
            "bare_irsim_steps_per_s": rate(wall["stock"]),
            "bare_irsim_fast_hits_steps_per_s": rate(wall["fast"]),
            "ratio": paired(wall, "stock"),
            "ratio_vs_fast_hits": paired(wall, "fast"),
            "ratio_of_totals": round(sum(wall["stock"]) / sum(wall["env"]), 4),
            # Per CPU-second of this process: less sensitive to other processes on a shared host.
            "env_steps_per_cpu_s": rate(cpu["env"]),
            "bare_irsim_steps_per_cpu_s": rate(cpu["stock"]),
            "bare_irsim_fast_hits_steps_per_cpu_s": rate(cpu["fast"]),
            "ratio_cpu": paired(cpu, "stock"),
            "ratio_cpu_vs_fast_hits": paired(cpu, "fast"),
            "episodes": episodes,
            "same_work": len(set(episodes.values())) == 1,
            "blas_threads": os.environ.get("OPENBLAS_NUM_THREADS"),
            "torch_threads": torch.get_num_threads(),
        }
    )
    return 0
