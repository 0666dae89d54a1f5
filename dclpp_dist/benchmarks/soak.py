"""`dclpp-dist bench soak`: memory of the learner and actor processes over a long training run.

Real training (learner updating under its rate limiter, actors at full rate, checkpoints on)
through the runtime's process entry points, in a temporary run directory, with a replay capacity
large enough not to wrap. The resident set (VmRSS, /proc/<pid>/status, pids from the status
topic) is read after a warm-up (60 s or 10 % of the run, whichever is smaller, or `--warmup-s`),
and not before the learner's first `FIRST_SAMPLE_MIN_UPDATES` updates (their optimiser state
and autograd buffers are allocated once, not leaked), and at the end.

The replay buffer is memory-mapped: its written pages count in the learner's RSS (as RssFile),
growing by design with every insert. Growth is therefore reported raw and with the replay
subtracted, both as expected (stored transitions x bytes per transition) and as measured (the
resident pages of the replay's mappings, from /proc/<pid>/smaps); RssAnon (heap, no file pages)
is reported too.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import add_config_flags, positive_int, print_json, variant_name

GOAL = "< 5 % over 30 minutes once the replay buffer's memory is accounted for"
WARMUP_MAX_S = 60.0
WARMUP_FRACTION = 0.1
PROGRESS_EVERY_S = 30.0
MAX_STEPS_PER_S_PER_ACTOR = 500
"""Upper bound on one actor's rate, to size a replay that does not wrap [env steps/s]."""
MIN_CAPACITY = 10_000
FIRST_SAMPLE_MIN_UPDATES = 10
FIRST_UPDATES_TIMEOUT_S = 900.0
"""A learner that has not made its first updates by then is reported, not waited for."""
CHECKPOINT_EVERY_ENV_STEPS = 1_000
"""Default checkpoint period here: a slow CPU learner throttles collection to a few steps/s, so
the run's 10 000 would checkpoint rarely, if at all, in a soak (`--set` overrides)."""


def positive_minutes(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 24 * 60:
        raise argparse.ArgumentTypeError(f"expected minutes in (0, 1440], got {text!r}")
    return value


def non_negative_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0 <= value < 24 * 3600:
        raise argparse.ArgumentTypeError(f"expected seconds in [0, 86400), got {text!r}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser("soak", help="RSS growth of learner and actors over a training run")
    p.add_argument(
        "--minutes",
        type=positive_minutes,
        default=30.0,
        help="length of the run once every process is up (default 30); the "
        "measured window is this less the warm-up, and starts no earlier than "
        f"the learner's {FIRST_SAMPLE_MIN_UPDATES}th update",
    )
    p.add_argument("--actors", type=positive_int, default=2, help="actor processes (default 2)")
    p.add_argument(
        "--warmup-s",
        type=non_negative_seconds,
        default=None,
        help=f"seconds before the first sample (default: {WARMUP_MAX_S:.0f} s or "
        f"{WARMUP_FRACTION:.0%} of the run, whichever is smaller)",
    )
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    p.add_argument(
        "--capacity",
        type=positive_int,
        default=None,
        help=f"replay capacity (default: minutes x 60 x {MAX_STEPS_PER_S_PER_ACTOR} "
        f"x actors, so that it does not wrap)",
    )
    add_config_flags(p)
    p.set_defaults(handler=run)


def make_config(args: argparse.Namespace, run_dir: Path, capacity: int):
    from dclpp_dist.config import load_config

    forced = [
        f"observation.variant={args.variant}",
        f"run.actors={args.actors}",
        "run.env_steps=1000000000000",
        f"replay.capacity={capacity}",
        "run.run_id=bench-soak",
        f"run.run_dir={run_dir}",
    ]
    defaults = [f"run.checkpoint_every_env_steps={CHECKPOINT_EVERY_ENV_STEPS}"]
    return load_config(args.config, defaults + list(args.overrides) + forced).checked()


def sample(live, replay_dir: Path, bytes_per_transition: int) -> dict[str, dict]:
    """Memory of every process now, by name (learner, actor-0, ...)."""
    from dclpp_dist.benchmarks.live_run import read_memory

    learner = live.learner
    out = {
        "learner": dict(
            read_memory(learner["pid"], replay_dir),
            pid=learner["pid"],
            replay_size=learner["replay_size"],
            env_steps=learner["env_steps"],
            updates=learner["updates"],
        )
    }
    out["learner"]["replay_expected_kb"] = learner["replay_size"] * bytes_per_transition // 1024
    for a in live.actors():
        out[f"actor-{a['id']}"] = dict(
            read_memory(a["pid"]), pid=a["pid"], env_steps=a["env_steps"]
        )
    return out


def _pct(start: float, end: float) -> float:
    return round(100.0 * (end - start) / start, 3) if start > 0 else float("nan")


def growth(start: dict, end: dict, minutes: float) -> dict:
    """Raw and replay-adjusted growth of one process between two samples."""
    out = {
        "pid": end["pid"],
        "rss_start_kb": start["rss_kb"],
        "rss_end_kb": end["rss_kb"],
        "growth_pct": _pct(start["rss_kb"], end["rss_kb"]),
        "rss_anon_start_kb": start["rss_anon_kb"],
        "rss_anon_end_kb": end["rss_anon_kb"],
        "anon_growth_pct": _pct(start["rss_anon_kb"], end["rss_anon_kb"]),
        "rss_file_start_kb": start["rss_file_kb"],
        "rss_file_end_kb": end["rss_file_kb"],
        "peak_rss_kb": end["peak_rss_kb"],
    }
    if "replay_expected_kb" in end:
        exp0, exp1 = start["replay_expected_kb"], end["replay_expected_kb"]
        res0, res1 = start["mapped_resident_kb"], end["mapped_resident_kb"]
        out.update(
            replay_expected_start_kb=exp0,
            replay_expected_end_kb=exp1,
            replay_resident_start_kb=res0,
            replay_resident_end_kb=res1,
            growth_pct_replay_adjusted=_pct(start["rss_kb"] - exp0, end["rss_kb"] - exp1),
            growth_pct_minus_replay_resident=_pct(start["rss_kb"] - res0, end["rss_kb"] - res1),
        )
    else:
        out["growth_pct_replay_adjusted"] = out["growth_pct"]
    adjusted = out["growth_pct_replay_adjusted"]
    out["growth_pct_replay_adjusted_per_30_min"] = (
        round(adjusted * 30.0 / minutes, 3)
        if minutes > 0 and math.isfinite(adjusted)
        else float("nan")
    )
    return out


def progress(live, started: float, total_s: float, replay_dir: Path) -> str:
    from dclpp_dist.benchmarks.live_run import read_memory

    learner = live.learner
    mem = read_memory(learner["pid"], replay_dir)
    parts = [
        f"[soak {time.monotonic() - started:5.0f}/{total_s:.0f}s] env_steps "
        f"{learner['env_steps']} updates {learner['updates']} replay {learner['replay_size']}"
        f"  learner rss {mem['rss_kb'] / 1024:.0f} MB (replay "
        f"{mem['mapped_resident_kb'] / 1024:.0f} MB, anon {mem['rss_anon_kb'] / 1024:.0f} MB)"
    ]
    for a in live.actors():
        parts.append(f"actor-{a['id']} {read_memory(a['pid'])['rss_kb'] / 1024:.0f} MB")
    return "  ".join(parts)


def pump_until(
    live, deadline: float, started: float, total_s: float, replay_dir: Path, state: dict
) -> None:
    while (left := deadline - time.monotonic()) > 0:
        live.pump(min(left, 1.0))
        if time.monotonic() - state["last"] >= PROGRESS_EVERY_S:
            state["last"] = time.monotonic()
            print(progress(live, started, total_s, replay_dir), file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.benchmarks.live_run import (
        START_TIMEOUT_S,
        LiveRun,
        exit_on_sigterm,
        transition_bytes,
    )
    from dclpp_dist.errors import UserError
    from dclpp_dist.learning.replay import STORAGE_SUBDIR

    exit_on_sigterm()
    total_s = args.minutes * 60.0
    warmup_s = (
        min(WARMUP_MAX_S, WARMUP_FRACTION * total_s) if args.warmup_s is None else args.warmup_s
    )
    if warmup_s >= total_s:
        raise UserError(
            f"--warmup-s {warmup_s:g} leaves nothing to measure in a "
            f"{total_s:g} s run (--minutes {args.minutes:g})"
        )
    capacity = args.capacity or max(
        MIN_CAPACITY, math.ceil(total_s * MAX_STEPS_PER_S_PER_ACTOR * args.actors)
    )
    per_transition = transition_bytes(args.variant)
    with tempfile.TemporaryDirectory(prefix="dclpp-soak-") as tmp:
        run_dir = Path(tmp) / "run"
        replay_dir = run_dir / "replay" / STORAGE_SUBDIR
        cfg = make_config(args, run_dir, capacity)
        with LiveRun(cfg, run_dir) as live:
            live.wait_for(lambda r: r.all_up(), START_TIMEOUT_S, "the learner and every actor")
            started = time.monotonic()
            state = {"last": started}
            print(
                f"[soak] all {args.actors + 1} processes up; first sample after "
                f"{warmup_s:.0f} s, last after {total_s:.0f} s",
                file=sys.stderr,
                flush=True,
            )
            pump_until(live, started + warmup_s, started, total_s, replay_dir, state)
            if live.learner["updates"] < FIRST_SAMPLE_MIN_UPDATES:
                print(
                    f"[soak] waiting for the learner's first {FIRST_SAMPLE_MIN_UPDATES} updates "
                    f"(it has {live.learner['updates']})",
                    file=sys.stderr,
                    flush=True,
                )
            live.wait_for(
                lambda r: r.learner["updates"] >= FIRST_SAMPLE_MIN_UPDATES,
                FIRST_UPDATES_TIMEOUT_S,
                f"the learner's first {FIRST_SAMPLE_MIN_UPDATES} updates",
            )
            first, t_first = sample(live, replay_dir, per_transition), time.monotonic()
            # The measured window keeps its length when the first updates came late.
            end = t_first + total_s - warmup_s
            pump_until(live, end, started, end - started, replay_dir, state)
            last, t_last = sample(live, replay_dir, per_transition), time.monotonic()
            learner = dict(live.learner)
            modes = sorted({a["mode"] for a in live.actors()})
        checkpoints = len(list((run_dir / "checkpoints").glob("*.pt")))
    missing = sorted(set(first) ^ set(last))
    if missing:
        raise UserError(f"processes seen in only one of the two samples: {missing}")
    measured_min = (t_last - t_first) / 60.0
    processes = {name: growth(first[name], last[name], measured_min) for name in sorted(last)}
    worst = max(p["growth_pct_replay_adjusted"] for p in processes.values())
    print_json(
        {
            "bench": "soak",
            "minutes": args.minutes,
            "actors": args.actors,
            "variant": args.variant,
            "warmup_s": round(warmup_s, 1),
            "first_sample_s": round(t_first - started, 1),
            "measured_minutes": round(measured_min, 3),
            "processes": processes,
            "learner_env_steps": {
                "start": first["learner"]["env_steps"],
                "end": learner["env_steps"],
            },
            "learner_updates": {"start": first["learner"]["updates"], "end": learner["updates"]},
            "replay_size": {
                "start": first["learner"]["replay_size"],
                "end": last["learner"]["replay_size"],
            },
            "replay_capacity": capacity,
            "replay_wrapped": learner["env_steps"] > capacity,
            "bytes_per_transition": per_transition,
            "checkpoints_written": checkpoints,
            "checkpoint_every_env_steps": cfg.run.checkpoint_every_env_steps,
            "warm_start_done": bool(learner.get("warm_start_done")),
            "actor_modes_end": modes,
            "transitions_lost": learner["transitions_lost"],
            "worst_growth_pct_replay_adjusted": worst,
            "goal": GOAL,
        }
    )
    return 0
