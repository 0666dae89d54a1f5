"""Every builder of a run in one place: each `make_*` takes only the config it needs.

Entry points (serial mode, learner process, actor process, evaluation) read like a table of
contents of these builders; nothing else constructs the core objects.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.provenance import code_commit


def make_env(cfg: Config, actor_id: int, task_stream: int = 0, first_episode: int = 0):
    """Actor `actor_id`'s env; its task stream starts at episode `first_episode` (a resume)."""
    from dclpp_dist.sim.env import NavEnv

    env = NavEnv(
        cfg.scenario,
        cfg.observation,
        run_seed=cfg.run.seed,
        actor_id=actor_id,
        task_stream=task_stream,
    )
    env.episode_index = int(first_episode)
    return env


def make_policy(cfg: Config):
    from dclpp_dist.learning.policy import Policy

    return Policy(cfg.model, cfg.observation.variant)


def make_actor(cfg: Config, actor_id: int, task_stream: int = 0, first_episode: int = 0):
    """An actor; `task_stream` 0 in serial mode, a fresh random one per actor process; its task
    stream starts at episode `first_episode` (a serial resume) with exploration noise of its own."""
    from dclpp_dist.runtime.actor import Actor
    from dclpp_dist.sim.expert import PIDExpert

    return Actor(
        make_env(cfg, actor_id, task_stream, first_episode),
        make_policy(cfg),
        PIDExpert(dt_s=cfg.scenario.step_time_s),
        actor_id=actor_id,
        chunk_transitions=cfg.transport.chunk_transitions,
        seed=(cfg.run.seed * 1_000_003 + actor_id + task_stream + 7_919 * int(first_episode))
        % 2**63,
    )


def make_learner(cfg: Config):
    import torch

    from dclpp_dist.learning.learner import Learner

    device = cfg.sac.device
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(
            f"--device {device}: CUDA is not available in this torch build "
            f"(torch {torch.__version__}); install a CUDA build or use --device cpu"
        )
    # Network initialisation, SAC noise and replay sampling follow the run seed.
    torch.manual_seed(cfg.run.seed)
    return Learner(cfg.model, cfg.sac, cfg.observation.variant, device=device)


def make_replay(cfg: Config, run_dir: Path):
    from dclpp_dist.learning.replay import make_replay as _make

    return _make(cfg.replay, Path(run_dir) / "replay", cfg.sac.batch_size, cfg.sac.device)


def make_limiter(cfg: Config):
    from dclpp_dist.learning.replay import UTDRateLimiter

    return UTDRateLimiter(
        cfg.sac.utd_ratio, cfg.replay.utd_error_buffer_updates, cfg.sac.batch_size
    )


def make_scalar_logger(cfg: Config, run_dir: Path):
    """TorchRL's CSV logger (default) or TensorBoard logger under `<run_dir>/logs`."""
    from torchrl.record.loggers import CSVLogger

    log_dir = str(Path(run_dir) / "logs")
    if cfg.run.logger == "tensorboard":
        try:
            from torchrl.record.loggers import TensorboardLogger

            return TensorboardLogger(exp_name="train", log_dir=log_dir)
        except Exception as exc:  # tensorboard is an optional extra
            raise UserError(
                f"run.logger=tensorboard needs `pip install tensorboard` ({exc})"
            ) from None
    return CSVLogger(exp_name="train", log_dir=log_dir)


RUN_LOG = "run_log.jsonl"
"""One JSON line per session start and end of a run: time, counters, code commit, host."""


def append_run_log(run_dir: Path, event: str, **fields) -> None:
    """Append one session event (start, stop, failed) to `<run_dir>/run_log.jsonl`; inside a
    Slurm job it carries the job, array task, node and restart count (`slurm_env.slurm_ids`)."""
    import datetime
    import platform

    from dclpp_dist import __version__
    from dclpp_dist.runtime.slurm_env import slurm_ids

    record = {
        "event": event,
        "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": code_commit(),
        "package_version": __version__,
        "host": platform.node(),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
        "argv": sys.argv[1:],
        **fields,
    }
    slurm = slurm_ids()
    if slurm:
        record["slurm"] = slurm
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / RUN_LOG, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, sort_keys=True) + "\n")


def write_run_config(cfg: Config, run_dir: Path) -> None:
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2, sort_keys=True))


def cpu_count() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def describe_learner_threads(local_actors: int) -> str:
    """Why the learner took the threads it did, for its start line."""
    cpus = cpu_count()
    if local_actors == 0:
        return f"one per CPU ({cpus})"
    base = f"{cpus} CPUs, one left to each of the {local_actors} local actor(s)"
    return base if cpus > local_actors else f"{base}: at least 1"


def learner_threads(cfg: Config, local_actors: int) -> int:
    """`sac.threads`, or the CPUs minus one for each actor on this machine (at least 1)."""
    return cfg.sac.threads or max(1, cpu_count() - local_actors)


def set_actor_threads() -> None:
    """One BLAS and torch thread per actor process (two fighting for a core swing the rate 3x)."""
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MKL_NUM_THREADS", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    import torch

    torch.set_num_threads(1)


def setup_logging(level: str = "INFO") -> None:
    logging.basicConfig(
        stream=sys.stderr,
        level=getattr(logging, level.upper(), logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
