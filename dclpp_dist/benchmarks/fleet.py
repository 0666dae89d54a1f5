"""`dclpp-dist bench fleet`: one real learner and N synthetic actors over Zenoh, measured.

The learner is the runtime's `learner_main` on the CPU, training as usual (UTD control on; with
`--collect-only` the pause is turned off by an unbounded `replay.utd_error_buffer_updates`, so
the learner trains flat out while the fleet offers its full rate). The actors are `synthetic_actor`s in
`--processes` processes, each with its own Zenoh session. After every actor is alive (`join_s`,
counted from the moment the processes, imports done, open their sessions) and `--warmup`
seconds, rates are taken over `--seconds` from the status messages' own clocks. Then the fleet
stops gracefully and the learner is given time to drain, so that sent = ingested can be checked
exactly. `updates_per_s_alone` is the same learner config (same builders) updating on a replay
of synthetic transitions in the bench process before the fleet starts: no transport, no ingest.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import (
    add_config_flags,
    positive_int,
    positive_number,
    print_json,
    variant_name,
)

positive_seconds = positive_number("seconds in (0, 3600]", 3600)
positive_rate = positive_number("steps/s in (0, 100000]", 100_000)

DEFAULT_CAPACITY = 200_000
"""Replay transitions kept; wrapping is harmless for a benchmark."""
UNBOUNDED_BUFFER_UPDATES = 10**15
"""A UTD error buffer no run reaches: the learner never waits and never pauses the fleet."""
DRAIN_TIMEOUT_S = 60.0
ALONE_SECONDS = 5.0
JOIN_TIMEOUT_S = 120.0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "fleet", help="one real learner and N synthetic actors (real wire traffic, no simulator)"
    )
    p.add_argument(
        "--actors", type=positive_int, required=True, metavar="N", help="synthetic actors"
    )
    p.add_argument(
        "--rate",
        type=positive_rate,
        default=100.0,
        metavar="STEPS_PER_S",
        help="env steps per second offered by each actor (default 100)",
    )
    p.add_argument(
        "--seconds",
        type=positive_seconds,
        default=20.0,
        metavar="S",
        help="measured window after join and warm-up (default 20)",
    )
    p.add_argument(
        "--warmup",
        type=positive_seconds,
        default=3.0,
        metavar="S",
        help="seconds run, unmeasured, once every actor is alive (default 3)",
    )
    p.add_argument(
        "--processes",
        type=positive_int,
        default=4,
        metavar="K",
        help="processes the synthetic actors are spread over (default 4)",
    )
    p.add_argument(
        "--collect-only",
        action="store_true",
        help="never pause the fleet (the learner still trains, flat out)",
    )
    p.add_argument(
        "--listen",
        default=None,
        metavar="EP",
        help="learner endpoint (default: a free loopback TCP port)",
    )
    p.add_argument("--run-id", default="bench-fleet", metavar="ID", help="run id")
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    p.add_argument(
        "--learner-threads",
        type=positive_int,
        default=None,
        metavar="T",
        help="torch threads of the learner, alone and in its process "
        "(OMP_NUM_THREADS; default: torch's own choice)",
    )
    p.add_argument(
        "--learner-cpus",
        type=cpu_list,
        default=None,
        metavar="LIST",
        help="CPUs for the learner and the alone measurement, e.g. 0 or 0-1 "
        "(default: all; with --fleet-cpus, a learner host beside a remote fleet)",
    )
    p.add_argument(
        "--fleet-cpus",
        type=cpu_list,
        default=None,
        metavar="LIST",
        help="CPUs for the synthetic actors and this observer (default: all)",
    )
    add_config_flags(p)
    p.set_defaults(handler=run)


def cpu_list(text: str) -> set[int]:
    """`0`, `0,2` or `0-3` as a set of CPU ids this process may use."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, _, hi = part.strip().partition("-")
            first, last = int(lo), int(hi or lo)
            if first < 0 or last < first:
                raise ValueError
            cpus.update(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected CPU ids like 0, 0,2 or 0-3, got {text!r}"
        ) from None
    allowed = os.sched_getaffinity(0)
    if not cpus <= allowed:
        raise argparse.ArgumentTypeError(
            f"CPUs {sorted(cpus - allowed)} are not available here (this process may use "
            f"{sorted(allowed)})"
        )
    return cpus


def make_config(args: argparse.Namespace, run_dir: Path):
    from dclpp_dist.config import load_config

    defaults = ["run.warmup_episodes=0", f"replay.capacity={DEFAULT_CAPACITY}"]
    forced = [
        f"observation.variant={args.variant}",
        f"run.actors={args.actors}",
        "run.env_steps=1000000000000",
        "run.checkpoint_every_env_steps=1000000000000",
        f"run.run_id={args.run_id}",
        f"run.run_dir={run_dir}",
        "sac.device=cpu",
    ]
    if args.collect_only:
        forced.append(f"replay.utd_error_buffer_updates={UNBOUNDED_BUFFER_UPDATES}")
    if getattr(args, "learner_threads", None) is not None:
        forced.append(f"sac.threads={args.learner_threads}")
    return load_config(args.config, defaults + list(args.overrides) + forced).checked()


class AloneLearner:
    """The learner's own builders on a replay of synthetic transitions, nothing else running."""

    def __init__(self, cfg, tmp: Path):
        from dclpp_dist.benchmarks.learner import synthetic_transitions
        from dclpp_dist.runtime import wiring

        self.learner = wiring.make_learner(cfg)
        self.replay = wiring.make_replay(cfg, tmp / "alone")
        self.replay.extend(
            synthetic_transitions(
                max(4 * cfg.sac.batch_size, 1000), cfg.observation.variant, seed=cfg.run.seed
            )
        )
        for _ in range(5):
            self.learner.update(self.replay.sample())

    def updates_per_s(self, seconds: float = ALONE_SECONDS, min_updates: int = 10) -> float:
        """SAC updates/s over at least `seconds` and `min_updates` updates."""
        n, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds or n < min_updates:
            self.learner.update(self.replay.sample())
            n += 1
        return n / (time.perf_counter() - start)


def rate(m0: dict, m1: dict, field: str) -> float:
    return (m1[field] - m0[field]) / max(m1["time"] - m0["time"], 1e-9)


def weights_latency(
    seen: dict[int, float], results: dict, since: float, until: float
) -> tuple[list[float], int]:
    """Seconds from a version's first sighting (by the observer or any actor) to its (or a newer
    version's) adoption by each actor, for versions the observer saw in [since, until]; and the
    (actor, version) pairs that never adopted it. The first sighting stands in for the publish
    time: on loopback it trails the learner's put by the delivery time only (milliseconds)."""
    latencies, missed = [], 0
    for version, t_seen in seen.items():
        if not since <= t_seen <= until:
            continue
        first = min(
            [t_seen] + [t for a in results.values() for v, t in a["adopted"] if v == version]
        )
        for actor in results.values():
            later = [t for v, t in actor["adopted"] if v >= version and t >= first]
            if later:
                latencies.append(min(later) - first)
            else:
                missed += 1
    return latencies, missed


def percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q / 100 * (len(values) - 1))))]


def run(args: argparse.Namespace) -> int:
    from dclpp_dist.benchmarks.fleet_run import FleetRun
    from dclpp_dist.benchmarks.live_run import (
        exit_on_sigterm,
        free_endpoint,
        read_cpu_s,
        read_memory,
    )
    from dclpp_dist.errors import UserError
    from dclpp_dist.runtime.supervisor import check_listen_endpoint
    from dclpp_dist.transport.keys import valid_run_id
    from dclpp_dist.transport.secret import run_secret

    exit_on_sigterm()
    if not valid_run_id(args.run_id):
        raise UserError(f"--run-id {args.run_id!r}: use letters, digits, '-' or '_'")
    listen = args.listen or free_endpoint()
    check_listen_endpoint(listen)
    n = args.actors
    if args.learner_threads is not None:
        # Read by torch at import in the spawned learner; set here for the alone measurement.
        os.environ["OMP_NUM_THREADS"] = str(args.learner_threads)
        import torch

        torch.set_num_threads(args.learner_threads)
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="dclpp-fleet-") as tmp:
        cfg = make_config(args, Path(tmp) / "run")
        secret = run_secret(cfg.transport.secret_file)
        alone_learner = AloneLearner(cfg, Path(tmp))
        own_cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, args.learner_cpus or own_cpus)  # alone: where the learner runs
        alone_before = alone_learner.updates_per_s()
        os.sched_setaffinity(0, args.fleet_cpus or own_cpus)  # the observer: with the fleet
        print(f"learner alone: {alone_before:.1f} updates/s", file=sys.stderr, flush=True)
        with FleetRun(
            cfg,
            Path(tmp) / "run",
            n_actors=n,
            processes=args.processes,
            rate_steps_per_s=args.rate,
            listen=listen,
            secret=secret,
            learner_cpus=args.learner_cpus,
            fleet_cpus=args.fleet_cpus,
        ) as fleet:
            print(
                f"learner up at {listen}, run {args.run_id}; starting {n} synthetic actors "
                f"in {len(fleet.groups)} processes",
                file=sys.stderr,
                flush=True,
            )
            fleet.start_fleet()
            join_s = fleet.wait_for(
                lambda f: f.learner["actors_alive"] == n and len(f.actors()) == n,
                JOIN_TIMEOUT_S,
                f"{n} actors alive",
            )
            joined_wall = time.time()
            print(f"{n} actors alive after {join_s:.1f} s", file=sys.stderr, flush=True)
            fleet.pump(args.warmup)
            pid = fleet.learner["pid"]
            l0 = dict(fleet.learner)
            cpu0, wall0, sent0 = read_cpu_s(pid), time.time(), fleet.sent_total()
            fleet.pump(args.seconds)
            l1 = dict(fleet.learner)
            statuses_heard = sum(time.time() - a["time"] < 3.0 for a in fleet.actors().values())
            cpu1, wall1, sent1 = read_cpu_s(pid), time.time(), fleet.sent_total()
            rss_mb = read_memory(pid)["rss_kb"] / 1024
            load_end = os.getloadavg()
            alive = [m["actors_alive"] for m in fleet.learner_history if m["time"] >= joined_wall]
            # Hold the fleet before stopping it: a session closed with chunks still queued
            # (backpressure) loses them after its last seq, where no tracker can count them.
            fleet.set_hold(True)
            sent_total = fleet.sent_total()
            drain_start = time.monotonic()
            try:
                fleet.wait_for(
                    lambda f: f.learner["env_steps"] >= sent_total,
                    DRAIN_TIMEOUT_S,
                    "the learner to ingest every transition sent",
                )
            except UserError as exc:
                print(f"dclpp-dist: {exc}", file=sys.stderr)
            drain_s = time.monotonic() - drain_start
            results = fleet.stop_fleet()
            fleet.pump(1.5)
            final = dict(fleet.learner)
            seen, frame_bytes = dict(fleet.weights_seen), fleet.weights_bytes
        # Again once the fleet and its learner are gone: load drifts on a shared machine.
        os.sched_setaffinity(0, args.learner_cpus or own_cpus)
        alone_after = alone_learner.updates_per_s()
        os.sched_setaffinity(0, own_cpus)
        alone = (alone_before + alone_after) / 2
    # Offered: the fleet's exact counters over the window (actor statuses use DROP and are the
    # first thing lost at saturation); ingested: the learner's own count and clock.
    offered = (sent1 - sent0) / (wall1 - wall0)
    ingested = rate(l0, l1, "env_steps")
    published = [v for v, t in seen.items() if wall0 <= t <= wall1]
    latencies, missed = weights_latency(seen, results, joined_wall, wall1)
    ingested_delta = max(l1["env_steps"] - l0["env_steps"], 1)
    p95 = percentile(latencies, 95)
    print_json(
        {
            "bench": "fleet",
            "actors": n,
            "processes": len(split_groups(n, args.processes)),
            "rate_steps_per_s": args.rate,
            "collect_only": bool(args.collect_only),
            "variant": args.variant,
            "seconds": args.seconds,
            "listen": listen,
            "run_id": args.run_id,
            "authenticated": secret is not None,
            "join_s": round(join_s, 2),
            "actors_alive_min": min(alive) if alive else None,
            "actors_alive_max": max(alive) if alive else None,
            "offered_transitions_per_s": round(offered, 1),
            "ingested_transitions_per_s": round(ingested, 1),
            "ingest_fraction": round(ingested / offered, 4) if offered else None,
            "transitions_sent_total": sent_total,
            "transitions_sent_total_at_exit": sum(r["transitions_sent"] for r in results.values()),
            "backlog_drain_s": round(drain_s, 2),
            "transitions_ingested_total": final["env_steps"],
            "transitions_lost": final["transitions_lost"],
            "actor_statuses_fresh_at_end": statuses_heard,
            "messages_rejected": final["messages_rejected"],
            "paused_collection_end": bool(l1.get("paused_collection")),
            "updates_per_s": round(rate(l0, l1, "updates"), 2),
            "updates_per_s_alone": round(alone, 2),
            "updates_per_s_alone_before_after": [round(alone_before, 2), round(alone_after, 2)],
            "updates_ratio": round(rate(l0, l1, "updates") / alone, 3) if alone else None,
            "weights_versions_in_window": len(published),
            "weights_frame_bytes": frame_bytes,
            "weights_bytes_per_s": round(len(published) * frame_bytes * n / (wall1 - wall0), 1),
            "weights_latency_p50_s": _round(percentile(latencies, 50)),
            "weights_latency_p95_s": _round(p95),
            "weights_latency_max_s": _round(max(latencies) if latencies else None),
            "weights_missed": missed,
            "learner_rss_mb": round(rss_mb, 1),
            "learner_cpu_fraction": round((cpu1 - cpu0) / (wall1 - wall0), 3),
            "learner_cpu_s_per_1k_transitions": round((cpu1 - cpu0) / ingested_delta * 1000, 4),
            "learner_threads": args.learner_threads,
            "learner_cpus": sorted(args.learner_cpus) if args.learner_cpus else None,
            "fleet_cpus": sorted(args.fleet_cpus) if args.fleet_cpus else None,
            "cpu_count": os.cpu_count(),
            "loadavg_start": [round(x, 2) for x in load_start],
            "loadavg_end": [round(x, 2) for x in load_end],
        }
    )
    return 0


def split_groups(n: int, k: int) -> list[list[int]]:
    from dclpp_dist.benchmarks.fleet_run import split_ids

    return split_ids(n, k)


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 4)
