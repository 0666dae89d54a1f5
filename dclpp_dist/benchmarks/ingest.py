"""`dclpp-dist bench ingest`: the learner's updates/s with and without an ingest load.

One `LearnerNode` over `LocalBus`, its replay pre-filled with synthetic transitions and its rate
limiter opened wide, polls for `--seconds` in each of three modes, interleaved `--rounds` times:
no load; a feeder thread putting `--rate` transitions/s of freshly encoded, HMAC-tagged chunks
decoded on the training thread (`inline`, what `learner` and `train` run by default); the same
load decoded by the ingest thread (`thread`, `transport.ingest_thread: true`). The feeder is a
thread of the same process and takes the GIL too: `bench fleet` measures the real thing.
"""

from __future__ import annotations

import tempfile
import threading
import time

import numpy as np

from dclpp_dist.cli_util import add_config_flags, positive_int, print_json, variant_name

SECRET = b"bench-ingest-secret"


def register(subparsers) -> None:
    p = subparsers.add_parser("ingest", help="learner updates/s with and without ingest load")
    p.add_argument("--seconds", type=float, default=10.0, help="per mode and round (default 10)")
    p.add_argument("--rounds", type=positive_int, default=2, help="interleaved rounds (default 2)")
    p.add_argument(
        "--rate",
        type=positive_int,
        default=10_000,
        help="ingest load [transitions/s] (default 10000)",
    )
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    p.add_argument("--threads", type=positive_int, default=1, help="torch intra-op threads")
    add_config_flags(p)
    p.set_defaults(handler=run)


class Feeder:
    """A thread putting chunks of `chunk` transitions at `rate` transitions/s."""

    def __init__(self, bus, keys, spec, rate: int, chunk: int, learner_epoch: int = 0):
        from dclpp_dist.transport.messages import new_incarnation

        self.bus, self.keys, self.rate, self.chunk = bus, keys, rate, chunk
        self.learner_epoch = learner_epoch
        """The learner's epoch, which a sealed chunk must name."""
        rng = np.random.default_rng(0)
        c, b, t = spec.channels, spec.n_bins, chunk
        self.arrays = dict(
            policy_version=np.full(t, -1),
            points=rng.random((t, b, c)),
            state=rng.random((t, spec.state_dim)),
            action=rng.uniform(-1, 1, (t, 2)),
            next_points=rng.random((t, b, c)),
            next_state=rng.random((t, spec.state_dim)),
            reward=rng.random(t),
            terminated=np.zeros(t, bool),
            truncated=np.zeros(t, bool),
        )
        self.incarnation, self.seq = new_incarnation(), 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        from dclpp_dist.transport.auth import Credentials
        from dclpp_dist.transport.messages import TransitionChunk, encode_transitions

        period = self.chunk / self.rate
        next_at = time.monotonic()
        while not self.stop.is_set():
            key = self.keys.transitions(0)
            frame = encode_transitions(
                TransitionChunk.from_arrays(
                    0,
                    self.incarnation,
                    self.seq,
                    self.seq * self.chunk,
                    self.arrays,
                    learner_epoch=self.learner_epoch,
                ),
                seal=Credentials(secret=SECRET).seal(self.keys.run_id, key),
            )
            self.bus.put(key, frame)
            self.seq += 1
            next_at += period
            time.sleep(max(0.0, next_at - time.monotonic()))


def measure(cfg, mode: str, seconds: float, rate: int, run_dir) -> dict:
    from dclpp_dist.benchmarks.learner import synthetic_transitions
    from dclpp_dist.learning.replay import UTDRateLimiter
    from dclpp_dist.runtime import wiring
    from dclpp_dist.runtime.learner_node import LearnerNode
    from dclpp_dist.transport.local_bus import LocalBus

    bus = LocalBus()
    wide = UTDRateLimiter(cfg.sac.utd_ratio, 1e15, cfg.sac.batch_size)
    node = LearnerNode(
        cfg,
        bus,
        wiring.make_learner(cfg),
        wiring.make_replay(cfg, run_dir),
        wide,
        run_dir,
        secret=SECRET,
        ingest_thread=mode == "thread",
    )
    node.replay.extend(synthetic_transitions(2000, cfg.observation.variant))
    node.env_steps = 2000
    feeder = (
        None
        if mode == "none"
        else Feeder(bus, node.keys, node.spec, rate, cfg.transport.chunk_transitions, node.epoch)
    )
    try:
        for _ in range(5):
            node.poll()  # warm-up
        if feeder is not None:
            feeder.thread.start()
        u0, s0, t0 = node.learner.updates, node.env_steps, time.monotonic()
        while time.monotonic() - t0 < seconds:
            node.poll()
        elapsed = time.monotonic() - t0
        return {
            "mode": mode,
            "updates_per_s": (node.learner.updates - u0) / elapsed,
            "ingested_per_s": (node.env_steps - s0) / elapsed,
            "rejected": node.messages_rejected,
        }
    finally:
        if feeder is not None:
            feeder.stop.set()
            feeder.thread.join(5)
        node.close(final_checkpoint=False)
        bus.close()


def run(args) -> int:
    import torch

    from dclpp_dist.config import load_config

    torch.set_num_threads(args.threads)
    overrides = [
        f"observation.variant={args.variant}",
        "replay.capacity=400000",
        "run.checkpoint_every_env_steps=1000000000",
        "run.env_steps=1000000000",
        *args.overrides,
    ]
    cfg = load_config(args.config, overrides).checked()
    results: dict[str, list[dict]] = {"none": [], "inline": [], "thread": []}
    with tempfile.TemporaryDirectory(prefix="dclpp-bench-ingest-") as tmp:
        for r in range(args.rounds):
            for mode in results:
                res = measure(cfg, mode, args.seconds, args.rate, f"{tmp}/{mode}{r}")
                results[mode].append(res)
                print(
                    f"round {r} {mode:6s}: {res['updates_per_s']:.1f} updates/s, "
                    f"{res['ingested_per_s']:.0f} transitions/s ingested",
                    flush=True,
                )
    summary = {
        m: {
            "updates_per_s": float(np.mean([x["updates_per_s"] for x in v])),
            "ingested_per_s": float(np.mean([x["ingested_per_s"] for x in v])),
        }
        for m, v in results.items()
    }
    print_json(
        {
            "bench": "ingest",
            "rate": args.rate,
            "threads": args.threads,
            "variant": args.variant,
            "seconds": args.seconds,
            "rounds": args.rounds,
            "modes": summary,
            "runs": results,
        }
    )
    return 0
