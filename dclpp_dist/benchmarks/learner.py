"""`dclpp-dist bench learner`: SAC updates per second, replay sampling included.

Fills a replay buffer with synthetic transitions of the variant's shapes, then times
`sample -> update` loops. `--naive` times the baseline instead: TorchRL's plain SACLoss with a
Conv1d encoder per Q estimate (and per actor), every forward pass recomputed; `--compare`
times both in interleaved rounds and reports the speedup.
On CUDA, each sample goes over in one pinned, non-blocking transfer;
`--set replay.prefetch_batches=4` also gathers samples in background threads, and
`--set replay.device_storage=true` keeps the replay in device memory. The warm-up (by default
until compilation and CUDA graph capture are done) is timed apart from the updates. On CUDA the
result also has GPU ms per update (CUDA events around each update), kernels per update (profiler)
and peak memory; `meets_goal` compares updates/s with GOAL_UPDATES_PER_S.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import (
    add_config_flags,
    config_from_args,
    positive_int,
    print_json,
    variant_name,
)

GOAL_UPDATES_PER_S = 1000.0
"""Target of the CUDA learner (issue #14): updates/s with batch 100 on one H100."""
EAGER_WARMUP_UPDATES = 3
"""Untimed updates in eager mode (lazy optimiser state, allocator); compile/capture add theirs."""
PROFILED_UPDATES = 3


def synthetic_transitions(n: int, variant: str, seed: int = 0):
    """`n` random transitions with the env's keys, shapes and dtypes (not physically consistent)."""
    import torch
    from tensordict import TensorDict

    from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS

    g = torch.Generator().manual_seed(seed)
    c = VARIANT_CHANNELS[variant]

    def points():
        p = torch.rand(n, 90, c, generator=g)
        theta = torch.linspace(-math.pi, math.pi, 91)[:-1].expand(n, -1)
        p[..., 0], p[..., 1] = theta.cos(), theta.sin()
        p[..., 2] = p[..., 2] * 5.0
        return p

    terminated = torch.rand(n, 1, generator=g) < 0.02
    truncated = (torch.rand(n, 1, generator=g) < 0.01) & ~terminated
    return TensorDict(
        {
            "points": points(),
            "state": torch.randn(n, STATE_DIM, generator=g),
            "action": torch.rand(n, 2, generator=g) * 2 - 1,
            "policy_version": torch.randint(-1, 10, (n,), generator=g),
            "next": {
                "points": points(),
                "state": torch.randn(n, STATE_DIM, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "terminated": terminated,
                "truncated": truncated,
                "done": terminated | truncated,
            },
        },
        batch_size=[n],
    )


def register(subparsers) -> None:
    p = subparsers.add_parser("learner", help="SAC updates/s on a synthetic replay buffer")
    p.add_argument("--updates", type=positive_int, default=50, help="timed updates (default 50)")
    p.add_argument(
        "--warmup",
        type=int,
        default=None,
        help=f"untimed updates first (default: {EAGER_WARMUP_UPDATES} after the ones "
        "compilation and CUDA graph capture take)",
    )
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    p.add_argument("--threads", type=positive_int, default=1, help="torch intra-op threads")
    p.add_argument("--fill", type=positive_int, default=5000, help="synthetic transitions stored")
    p.add_argument(
        "--naive",
        action="store_true",
        help="baseline: plain SACLoss, one Conv1d encoder per Q network",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="also time the --naive baseline, interleaved, and report the speedup",
    )
    p.add_argument("--compile", action="store_true", help="torch.compile the update")
    p.add_argument("--cudagraphs", action="store_true", help="capture the update in a CUDA graph")
    p.add_argument(
        "--sync-metrics",
        action="store_true",
        help="read float metrics after every update (one host sync each)",
    )
    add_config_flags(p)
    p.set_defaults(handler=run)


def _naive_updater(cfg, variant: str, device):
    import torch
    from torchrl.objectives import SoftUpdate

    from dclpp_dist.learning.learner import make_naive_loss, motion_lambda_at
    from dclpp_dist.learning.models import Actor, QNetwork

    actor = Actor(cfg.model, variant, point_layer="conv1d").to(device)
    loss = make_naive_loss(actor, QNetwork(cfg.model, variant, "conv1d").to(device), cfg.sac)
    updater = SoftUpdate(loss, tau=cfg.sac.tau)
    actor_optim = torch.optim.Adam(
        loss.actor_network_params.values(True, True), lr=cfg.sac.actor_lr
    )
    critic_optim = torch.optim.Adam(
        loss.qvalue_network_params.values(True, True), lr=cfg.sac.critic_lr
    )
    state = {"updates": 0}

    def update(batch):
        batch = batch.to(device, non_blocking=True)  # replay samples stay on the CPU
        lam = motion_lambda_at(state["updates"], cfg.model.motion_warmup_updates)
        lam_t = torch.full((batch.shape[0], 1), lam, device=device)
        batch.set("motion_lambda", lam_t)
        batch.set(("next", "motion_lambda"), lam_t)
        out = loss(batch)
        actor_optim.zero_grad(set_to_none=True)
        critic_optim.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        critic_optim.step()
        actor_optim.step()
        updater.step()
        state["updates"] += 1

    return update


def _cuda_kernels_per_update(update, sample, device, n: int = PROFILED_UPDATES):
    """CUDA kernels and copies the profiler records per update (None when it cannot tell)."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    try:
        batches = [sample() for _ in range(n)]
        torch.cuda.synchronize(device)
        with profile(activities=[ProfilerActivity.CUDA]) as prof:
            for batch in batches:
                update(batch)
            torch.cuda.synchronize(device)
        kernels = [e for e in prof.events() if e.device_type == torch.autograd.DeviceType.CUDA]
        return round(len(kernels) / n, 1) if kernels else None
    except Exception:  # a missing CUPTI must not cost the measurement of everything else
        return None


def run(args: argparse.Namespace) -> int:
    import torch

    from dclpp_dist.errors import UserError
    from dclpp_dist.learning.learner import Learner
    from dclpp_dist.learning.replay import drain_prefetch, make_replay

    extra = []
    if args.compile:
        extra.append("sac.compile=true")
    if args.cudagraphs:
        extra.append("sac.cudagraphs=true")
    cfg = config_from_args(args, extra)
    try:
        device = torch.device(args.device)
    except RuntimeError:
        raise UserError(f"--device: not a torch device: {args.device!r}") from None
    cuda = device.type == "cuda"
    if cuda and not torch.cuda.is_available():
        raise UserError("--device cuda: CUDA is not available on this machine")
    if args.warmup is not None and args.warmup < 0:
        raise UserError(f"--warmup must be >= 0, got {args.warmup}")
    torch.set_num_threads(args.threads)
    torch.manual_seed(cfg.run.seed)
    batch_size = cfg.sac.batch_size
    if args.fill < batch_size:
        raise UserError(f"--fill must be >= sac.batch_size ({batch_size})")

    def sync():
        if cuda:
            torch.cuda.synchronize(device)

    with tempfile.TemporaryDirectory(prefix="dclpp-bench-") as tmp:
        replay_cfg = dataclasses.replace(cfg.replay, capacity=args.fill)
        rb = make_replay(replay_cfg, Path(tmp), batch_size, device)
        rb.extend(synthetic_transitions(args.fill, args.variant, seed=cfg.run.seed))
        updaters = {}
        learner = None
        if not args.naive:
            learner = Learner(cfg.model, cfg.sac, args.variant, device)
            learner.before_capture = lambda: drain_prefetch(rb)
            updaters["ours"] = learner.step if args.sync_metrics else learner.update
        if args.naive or args.compare:
            updaters["naive"] = _naive_updater(cfg, args.variant, device)
        warmup = args.warmup
        if warmup is None:
            warmup = EAGER_WARMUP_UPDATES + (learner.warmup_updates if learner else 0)

        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
        start = time.perf_counter()
        for update in updaters.values():
            for _ in range(warmup):
                update(rb.sample())
        sync()
        warmup_s = time.perf_counter() - start
        # Interleaved rounds, so that both sides see the same machine load when comparing.
        rounds = 5 if len(updaters) > 1 else 1
        seconds = dict.fromkeys(updaters, 0.0)
        sample_s = dict.fromkeys(updaters, 0.0)
        counts = dict.fromkeys(updaters, 0)
        events = {name: [] for name in updaters}
        for r in range(rounds):
            for name, update in updaters.items():
                n = args.updates // rounds + (1 if r < args.updates % rounds else 0)
                if name == "naive" and len(updaters) > 1:
                    n = max(1, n // 4)  # the baseline is several times slower
                start = time.perf_counter()
                for _ in range(n):
                    t0 = time.perf_counter()
                    batch = rb.sample()
                    sample_s[name] += time.perf_counter() - t0
                    if cuda:
                        pair = (
                            torch.cuda.Event(enable_timing=True),
                            torch.cuda.Event(enable_timing=True),
                        )
                        pair[0].record()
                        update(batch)
                        pair[1].record()
                        events[name].append(pair)
                    else:
                        update(batch)
                sync()
                seconds[name] += time.perf_counter() - start
                counts[name] += n
        main = "naive" if args.naive else "ours"
        kernels = _cuda_kernels_per_update(updaters[main], rb.sample, device) if cuda else None
        if learner is not None and not args.sync_metrics:
            final = learner.last_metrics()
            if not all(math.isfinite(v) for v in final.values()):
                raise UserError(f"non-finite metrics after the benchmark: {final}")
        drain_prefetch(rb)

    rate = counts[main] / seconds[main]
    gpu_ms = (
        round(sum(a.elapsed_time(b) for a, b in events[main]) / counts[main], 4) if cuda else None
    )
    result = {
        "bench": "learner",
        "updates": counts[main],
        "seconds": round(seconds[main], 4),
        "updates_per_s": round(rate, 2),
        "batch_size": batch_size,
        "device": str(device),
        "variant": args.variant,
        "threads": args.threads,
        "naive": args.naive,
        "compile": cfg.sac.compile,
        "cudagraphs": cfg.sac.cudagraphs,
        "captured": bool(learner is not None and learner.captured),
        "prefetch_batches": cfg.replay.prefetch_batches,
        "device_storage": cfg.replay.device_storage,
        "sync_metrics": args.sync_metrics,
        "fill": args.fill,
        "torch": torch.__version__,
        "goal_updates_per_s": GOAL_UPDATES_PER_S,
        "meets_goal": rate >= GOAL_UPDATES_PER_S,
        "wall_ms_per_update": round(1000 * seconds[main] / counts[main], 4),
        "gpu_ms_per_update": gpu_ms,
        "sample_ms_per_update": round(1000 * sample_s[main] / counts[main], 4),
        "kernels_per_update": kernels,
        "warmup_updates": warmup,
        "warmup_s": round(warmup_s, 3),
        "peak_memory_mib": (
            round(torch.cuda.max_memory_allocated(device) / 2**20, 1) if cuda else None
        ),
    }
    if len(updaters) > 1:
        naive_rate = counts["naive"] / seconds["naive"]
        result["naive_updates"] = counts["naive"]
        result["naive_updates_per_s"] = round(naive_rate, 2)
        result["speedup"] = round(result["updates_per_s"] / naive_rate, 2)
    print_json(result)
    return 0
