"""`dclpp-dist bench scaling`: aggregate environment steps/s with N actor processes.

For each N, a fresh run of the real runtime: a learner process and N actor processes over Zenoh
on loopback. The learner is `collect_only` (it inserts every chunk but never updates and never
pauses collection), so the rate limiter does not throttle the actors and the figure is pure
collection: env + policy + encoding + transport + insert. After every actor runs in the mode the
run asks for (the policy, once the warm start is over; `run.warmup_episodes` is 0 here unless
`--set`) and `--warmup` more seconds, the rate is the learner's inserted transitions over
`--seconds`, timed by the status messages' own clocks.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import add_config_flags, positive_number, print_json, variant_name

positive_seconds = positive_number("seconds in (0, 3600]", 3600)

GOAL = "≥ 0.9 × N × one actor while N ≤ free cores"
DEFAULT_CAPACITY = 100_000
"""Replay transitions kept; wrapping is harmless here, nothing samples."""


def actor_counts(text: str) -> list[int]:
    try:
        counts = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        counts = []
    if not counts or any(n < 1 for n in counts) or len(set(counts)) != len(counts):
        raise argparse.ArgumentTypeError(
            f"expected distinct positive integers like 1,2,4, got {text!r}"
        )
    return counts


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "scaling",
        help="aggregate env steps/s with N actor processes (learner collects only, never trains)",
    )
    p.add_argument(
        "--actors",
        type=actor_counts,
        default=[1, 2],
        metavar="N,N,...",
        help="actor process counts to measure, one fresh run each (default 1,2)",
    )
    p.add_argument(
        "--seconds",
        type=positive_seconds,
        default=20.0,
        help="measured window per N, after warm-up (default 20)",
    )
    p.add_argument(
        "--warmup",
        type=positive_seconds,
        default=5.0,
        help="seconds run, unmeasured, once every actor is up (default 5)",
    )
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    add_config_flags(p)
    p.set_defaults(handler=run)


def make_config(args: argparse.Namespace, n_actors: int, run_dir: Path):
    from dclpp_dist.config import load_config

    defaults = ["run.warmup_episodes=0", f"replay.capacity={DEFAULT_CAPACITY}"]
    forced = [
        f"observation.variant={args.variant}",
        f"run.actors={n_actors}",
        "run.env_steps=1000000000000",
        "run.checkpoint_every_env_steps=1000000000000",
        f"run.run_id=bench-scaling-{n_actors}",
        f"run.run_dir={run_dir}",
    ]
    return load_config(args.config, defaults + list(args.overrides) + forced).checked()


def in_run_mode(live) -> bool:
    """Every actor is up and in the mode the learner's warm-start state asks for."""
    if not live.all_up():
        return False
    want = "policy" if live.learner.get("warm_start_done") else "pid"
    return all(a["mode"] == want for a in live.actors())


def measure(args: argparse.Namespace, n_actors: int) -> dict:
    """One fresh run with `n_actors` actors; rates over the measured window."""
    from dclpp_dist.benchmarks.live_run import START_TIMEOUT_S, LiveRun, read_cpu_s

    with tempfile.TemporaryDirectory(prefix="dclpp-scaling-") as tmp:
        cfg = make_config(args, n_actors, Path(tmp) / "run")
        with LiveRun(cfg, Path(tmp) / "run", collect_only=True) as live:
            live.wait_for(in_run_mode, START_TIMEOUT_S, f"{n_actors} actors to run")
            live.pump(args.warmup)
            learner0, actors0 = dict(live.learner), live.actors()
            pids = [live.learner["pid"]] + [a["pid"] for a in actors0]
            cpu0, wall0 = [read_cpu_s(p) for p in pids], time.monotonic()
            live.pump(args.seconds)
            cpu1, wall1 = [read_cpu_s(p) for p in pids], time.monotonic()
            learner1, actors1 = dict(live.learner), live.actors()
    if len(actors1) != n_actors:
        from dclpp_dist.errors import UserError

        raise UserError(f"only {len(actors1)} of {n_actors} actors reported in the window")

    def rate(m0, m1):
        return (m1["env_steps"] - m0["env_steps"]) / max(m1["time"] - m0["time"], 1e-9)

    before = {a["id"]: a for a in actors0}
    cpu = [(c1 - c0) / (wall1 - wall0) for c0, c1 in zip(cpu0, cpu1)]
    return {
        "env_steps_per_s": rate(learner0, learner1),
        "per_actor_steps_per_s": [round(rate(before[a["id"]], a), 1) for a in actors1],
        "learner_cpu_fraction": round(cpu[0], 3),
        "actor_cpu_fraction": [round(c, 3) for c in cpu[1:]],
        "modes": sorted({a["mode"] for a in actors1}),
        "transitions_lost": learner1["transitions_lost"],
        "paused": bool(learner1.get("paused_collection")),
        "updates": learner1["updates"],
    }


def run(args: argparse.Namespace) -> int:
    import sys

    from dclpp_dist.benchmarks.live_run import exit_on_sigterm

    exit_on_sigterm()
    cpus = os.cpu_count() or 1
    free = max(cpus - 1, 0)
    results, load = {}, {}
    for n in args.actors:
        results[n] = measure(args, n)
        load[str(n)] = round(os.getloadavg()[0], 2)
        print(
            f"{n} actor(s): {results[n]['env_steps_per_s']:.1f} env steps/s "
            f"(per actor {results[n]['per_actor_steps_per_s']})",
            file=sys.stderr,
            flush=True,
        )
    base_n = 1 if 1 in results else min(results)
    base = results[base_n]["env_steps_per_s"] / base_n

    print_json(
        {
            "bench": "scaling",
            "actors": args.actors,
            "variant": args.variant,
            "seconds": args.seconds,
            "warmup_s": args.warmup,
            "env_steps_per_s": {str(n): round(r["env_steps_per_s"], 1) for n, r in results.items()},
            "per_actor_steps_per_s": {
                str(n): r["per_actor_steps_per_s"] for n, r in results.items()
            },
            "efficiency": {
                str(n): round(r["env_steps_per_s"] / (n * base), 3)
                for n, r in results.items()
                if n != base_n and base > 0
            },
            "efficiency_base_actors": base_n,
            "learner_cpu_fraction": {str(n): r["learner_cpu_fraction"] for n, r in results.items()},
            "actor_cpu_fraction": {str(n): r["actor_cpu_fraction"] for n, r in results.items()},
            "actor_modes": {str(n): r["modes"] for n, r in results.items()},
            "transitions_lost": {str(n): r["transitions_lost"] for n, r in results.items()},
            "learner_updates": {str(n): r["updates"] for n, r in results.items()},
            "cpu_count": cpus,
            "free_cores": free,
            "within_free_cores": {str(n): n <= free for n in results},
            "loadavg_1m_after": load,
            "goal": GOAL,
        }
    )
    return 0
