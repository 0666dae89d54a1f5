"""Serial mode: the learner node and one actor node in one process over `LocalBus`.

The same components as the distributed runtime, interleaved by one loop: the debugging path and
the fast end-to-end test.
"""

from __future__ import annotations

import logging
import sys
import time
from pathlib import Path

from dclpp_dist.config import Config
from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.actor_node import ActorNode
from dclpp_dist.runtime.learner_node import LearnerNode
from dclpp_dist.transport.local_bus import LocalBus

log = logging.getLogger("dclpp.serial")


def progress_line(node: LearnerNode, started: float) -> str:
    from dclpp_dist.runtime import progress

    return progress.progress_line(
        node.status_fields(),
        node.cfg.run.env_steps,
        node.cfg.sac.utd_ratio,
        time.monotonic() - started,
        node.start_counts,
        "policy" if node.warm_start_done else "pid warm-start",
    )


def set_serial_threads(cfg: Config) -> int:
    """Give the learner `sac.threads`, or the CPUs minus one for the actor that shares this
    process, as the distributed learner gets (`wiring.learner_threads`); returns the count.

    torch's own default, one thread per CPU, oversubscribes a busy box: beside two other
    CPU-bound processes on 2 cores the smoke run made 0.3 updates/s with it and 6.2 with one.
    """
    import torch

    threads = wiring.learner_threads(cfg, local_actors=1)
    torch.set_num_threads(threads)
    return threads


def run_serial(
    cfg: Config,
    run_dir: str | Path,
    *,
    resume: bool = False,
    progress_every_s: float = 10.0,
    out=sys.stderr,
    should_stop=lambda: False,
) -> LearnerNode:
    """Train to `cfg.run.env_steps` in this process; returns the closed learner node.

    `resume`: continue from the run directory's newest checkpoint and replay snapshot (weights,
    optimisers, counters, lambda, warm-start progress); the actor's task stream continues after
    the episodes already counted, so no task is played twice.
    """
    from dclpp_dist.runtime.run_lock import lock_run_dir

    run_dir = Path(run_dir)
    with lock_run_dir(run_dir):  # one learner per run directory, serial ones too
        return _run_serial(cfg, run_dir, resume, progress_every_s, out, should_stop)


def _run_serial(
    cfg: Config, run_dir: Path, resume: bool, progress_every_s: float, out, should_stop
) -> LearnerNode:
    from dclpp_dist.runtime.lineage import take_epoch
    from dclpp_dist.runtime.resume import restore_learner

    wiring.write_run_config(cfg, run_dir)
    threads = set_serial_threads(cfg)
    log.info(
        "serial learner: %d torch thread(s) (%s)",
        threads,
        "sac.threads" if cfg.sac.threads else wiring.describe_learner_threads(1),
    )
    bus = LocalBus()
    learner = wiring.make_learner(cfg)
    replay = wiring.make_replay(cfg, run_dir)
    counters = restore_learner(run_dir, cfg, learner, replay) if resume else None
    epoch = take_epoch(run_dir, (counters or {}).get("learner_epoch"))
    node = LearnerNode(
        cfg,
        bus,
        learner,
        replay,
        wiring.make_limiter(cfg),
        run_dir,
        counters=counters,
        scalar_logger=wiring.make_scalar_logger(cfg, run_dir),
        epoch=epoch,
    )
    actor = ActorNode(
        cfg.run.run_id,
        bus,
        wiring.make_actor(cfg, actor_id=0, first_episode=node.episodes),
        status_every_s=cfg.transport.status_every_s,
        # One loop, no network: a long learner poll (a checkpoint) is not silence,
        # and waiting on the clock would make the run depend on the machine's speed.
        learner_silent_s=None,
        # The loop drains the bus every round, so nothing queues; credits (renewed by the
        # learner's control every 0.5 s) would only hold the actor back between two.
        credit_chunks=None,
    )
    wiring.append_run_log(
        run_dir,
        "start",
        mode="serial",
        resume=resume,
        env_steps=node.env_steps,
        updates=learner.updates,
    )
    started = last_progress = time.monotonic()
    try:
        while not node.finished and not should_stop():
            actor.poll()
            node.poll()
            if time.monotonic() - last_progress >= progress_every_s:
                last_progress = time.monotonic()
                print(progress_line(node, started), file=out, flush=True)
    finally:
        actor.close()
        node.drain()
        node.close()
        bus.close()
        wiring.append_run_log(
            run_dir,
            "failed" if node.failed else "stop",
            mode="serial",
            env_steps=node.env_steps,
            updates=learner.updates,
            wall_time_s=round(node.wall_time_s, 1),
            reason=node.failed,
        )
    print(progress_line(node, started), file=out, flush=True)
    return node
