"""`dclpp-dist bench learner`: SAC updates per second, replay sampling included.

Fills a memmap replay buffer with synthetic transitions of the variant's shapes, then times
`sample -> update` loops. `--naive` times the baseline instead: TorchRL's plain SACLoss with a
Conv1d encoder per Q estimate (and per actor), every forward pass recomputed; `--compare`
times both in interleaved rounds and reports the speedup.
On CUDA, samples are pinned and copied asynchronously; `--set replay.prefetch_batches=4`
also gathers them in background threads.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import tempfile
import time
from pathlib import Path

from dclpp_dist.cli_util import add_config_flags, config_from_args, positive_int, print_json, variant_name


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
    return TensorDict({
        "points": points(), "state": torch.randn(n, STATE_DIM, generator=g),
        "action": torch.rand(n, 2, generator=g) * 2 - 1,
        "policy_version": torch.randint(-1, 10, (n,), generator=g),
        "next": {"points": points(), "state": torch.randn(n, STATE_DIM, generator=g),
                 "reward": torch.randn(n, 1, generator=g), "terminated": terminated,
                 "truncated": truncated, "done": terminated | truncated},
    }, batch_size=[n])


def register(subparsers) -> None:
    p = subparsers.add_parser("learner", help="SAC updates/s on a synthetic replay buffer")
    p.add_argument("--updates", type=positive_int, default=50, help="timed updates (default 50)")
    p.add_argument("--warmup", type=int, default=3, help="untimed updates first (default 3)")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--variant", type=variant_name, default="b0", help="observation variant")
    p.add_argument("--threads", type=positive_int, default=1, help="torch intra-op threads")
    p.add_argument("--fill", type=positive_int, default=5000, help="synthetic transitions stored")
    p.add_argument("--naive", action="store_true",
                   help="baseline: plain SACLoss, one Conv1d encoder per Q network")
    p.add_argument("--compare", action="store_true",
                   help="also time the --naive baseline, interleaved, and report the speedup")
    p.add_argument("--compile", action="store_true", help="torch.compile the update")
    p.add_argument("--cudagraphs", action="store_true", help="capture the update in a CUDA graph")
    p.add_argument("--sync-metrics", action="store_true",
                   help="read float metrics after every update (one host sync each)")
    add_config_flags(p)
    p.set_defaults(handler=run)


def _naive_updater(cfg, variant: str, device):
    import torch
    from torchrl.objectives import SoftUpdate

    from dclpp_dist.learner import make_naive_loss, motion_lambda_at
    from dclpp_dist.models import Actor, QNetwork

    actor = Actor(cfg.model, variant, point_layer="conv1d").to(device)
    loss = make_naive_loss(actor, QNetwork(cfg.model, variant, "conv1d").to(device), cfg.sac)
    updater = SoftUpdate(loss, tau=cfg.sac.tau)
    actor_optim = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.sac.actor_lr)
    critic_optim = torch.optim.Adam(loss.qvalue_network_params.values(True, True),
                                    lr=cfg.sac.critic_lr)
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


def run(args: argparse.Namespace) -> int:
    import torch

    from dclpp_dist.errors import UserError
    from dclpp_dist.learner import Learner
    from dclpp_dist.replay import make_replay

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
    if device.type == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: CUDA is not available on this machine")
    torch.set_num_threads(args.threads)
    torch.manual_seed(cfg.run.seed)
    batch_size = cfg.sac.batch_size
    if args.fill < batch_size:
        raise UserError(f"--fill must be >= sac.batch_size ({batch_size})")

    with tempfile.TemporaryDirectory(prefix="dclpp-bench-") as tmp:
        replay_cfg = dataclasses.replace(cfg.replay, capacity=args.fill)
        rb = make_replay(replay_cfg, Path(tmp), batch_size, device)
        rb.extend(synthetic_transitions(args.fill, args.variant, seed=cfg.run.seed))
        updaters = {}
        if not args.naive:
            learner = Learner(cfg.model, cfg.sac, args.variant, device)
            updaters["ours"] = learner.step if args.sync_metrics else learner.update
        if args.naive or args.compare:
            updaters["naive"] = _naive_updater(cfg, args.variant, device)

        def sync():
            if device.type == "cuda":
                torch.cuda.synchronize(device)

        for update in updaters.values():
            for _ in range(args.warmup):
                update(rb.sample())
        sync()
        # Interleaved rounds, so that both sides see the same machine load when comparing.
        rounds = 5 if len(updaters) > 1 else 1
        seconds = dict.fromkeys(updaters, 0.0)
        counts = dict.fromkeys(updaters, 0)
        for r in range(rounds):
            for name, update in updaters.items():
                n = args.updates // rounds + (1 if r < args.updates % rounds else 0)
                if name == "naive" and len(updaters) > 1:
                    n = max(1, n // 4)  # the baseline is several times slower
                start = time.perf_counter()
                for _ in range(n):
                    update(rb.sample())
                sync()
                seconds[name] += time.perf_counter() - start
                counts[name] += n
        if "ours" in updaters and not args.sync_metrics:
            final = learner.last_metrics()
            if not all(math.isfinite(v) for v in final.values()):
                raise UserError(f"non-finite metrics after the benchmark: {final}")

    main = "naive" if args.naive else "ours"
    result = {
        "bench": "learner", "updates": counts[main], "seconds": round(seconds[main], 4),
        "updates_per_s": round(counts[main] / seconds[main], 2), "batch_size": batch_size,
        "device": str(device), "variant": args.variant, "threads": args.threads,
        "naive": args.naive, "compile": cfg.sac.compile, "cudagraphs": cfg.sac.cudagraphs,
        "sync_metrics": args.sync_metrics, "fill": args.fill, "torch": torch.__version__,
    }
    if len(updaters) > 1:
        naive_rate = counts["naive"] / seconds["naive"]
        result["naive_updates"] = counts["naive"]
        result["naive_updates_per_s"] = round(naive_rate, 2)
        result["speedup"] = round(result["updates_per_s"] / naive_rate, 2)
    print_json(result)
    return 0
