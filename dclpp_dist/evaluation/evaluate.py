"""Deterministic evaluation on the fixed validation tasks, one IR-SIM world per worker process.

A checkpoint is played on the first `tasks` of the 100 validation tasks with the deterministic
policy (squashed mean of the top-logit mixture component), each task an independent episode in
a spawned worker process (IR-SIM's RNG and parameters are process-global). Results are sorted by
task seed, so the same checkpoint gives the same results whatever the worker count.

    doc = evaluate_checkpoint("runs/b0_seed1/checkpoints/step_000010000.pt", tasks=100, workers=4)
    doc["metrics"]["rates"]["success"]          # also in step_000010000.eval.json / .eval.csv
    doc = evaluate_expert(load_config(), tasks=10)   # the PID expert baseline, nothing written
    doc = evaluate_baseline(load_config(), "random")  # also "still" (zero velocity), "pid",
                                                      # "avoider" (sees true obstacle states)
    doc = evaluate_checkpoint(path, tasks=20, write=False, empty_scan=True)  # scan ablation

`empty_scan` plays the policy with every scan bin replaced by an empty bin (what it would see
with no obstacle in range, `NavEnv.empty_points`): a policy that uses its scan does worse so.

`progress(label, done, total, successes)` is called after every finished episode.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from dclpp_dist.config import Config, config_from_dict
from dclpp_dist.errors import UserError

Progress = Callable[[str, int, int, int], None]
"""progress(label, episodes done, episodes total, successes so far)."""
DEFAULT_MAX_WORKERS = 4
EXPERT_LABEL = "pid_expert"
BASELINES = {
    "pid": EXPERT_LABEL,
    "avoider": "privileged_avoider",
    "random": "random_actions",
    "still": "standing_still",
}
"""Baseline agents of the results table (`--baseline NAME`) and the label each is filed under."""
_WORKER_ENV = {
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "MPLBACKEND": "Agg",
}
_POLICY_KEYS = ("policy", "policy_version", "motion_lambda")


def default_workers() -> int:
    """min(4, CPU count)."""
    return max(1, min(DEFAULT_MAX_WORKERS, os.cpu_count() or 1))


# ------------------------------------------------------------------------------------ episodes


class Agent(Protocol):
    """What plays an evaluation episode.

    agent.reset(task_seed)                         # at every episode start
    action = agent.act(points (N, C), state (8,))  # (2,) in [-1, 1]
    """

    def reset(self, task_seed: int = 0) -> None: ...

    def act(self, points, state): ...


class PolicyAgent:
    """A `Policy` acting deterministically."""

    def __init__(self, policy) -> None:
        self.policy = policy

    def reset(self, task_seed: int = 0) -> None:
        pass

    def act(self, points, state):
        return self.policy.act(points, state, deterministic=True)


class EmptyScanAgent:
    """An agent that sees `empty_points` (n_bins, C) instead of every real scan."""

    def __init__(self, agent: Agent, empty_points) -> None:
        import numpy as np

        self.agent = agent
        self.empty_points = np.array(empty_points, dtype=np.float32)

    def reset(self, task_seed: int = 0) -> None:
        self.agent.reset(task_seed)

    def act(self, points, state):
        if points is not None and points.shape != self.empty_points.shape:
            raise ValueError(
                f"points {points.shape} do not match the empty scan {self.empty_points.shape}"
            )
        return self.agent.act(self.empty_points, state)


class ExpertAgent:
    """The PID expert, which reads only the state vector."""

    def __init__(self, expert) -> None:
        self.expert = expert

    def reset(self, task_seed: int = 0) -> None:
        self.expert.reset()

    def act(self, points, state):
        return self.expert.act(state)


class RandomAgent:
    """Uniformly random actions in [-1, 1]^2, drawn from a generator seeded by the task seed
    (so that results do not depend on which worker plays which task)."""

    def __init__(self) -> None:
        import numpy as np

        self._np = np
        self.rng = np.random.default_rng(0)

    def reset(self, task_seed: int = 0) -> None:
        self.rng = self._np.random.default_rng([int(task_seed), 0x5EED])

    def act(self, points, state):
        return self.rng.uniform(-1.0, 1.0, size=2).astype("float32")


class StillAgent:
    """Zero velocity: a_v = -1 maps to v = 0 (eq. of `env.velocity_targets`), a_omega = 0."""

    def reset(self, task_seed: int = 0) -> None:
        pass

    def act(self, points, state):
        import numpy as np

        return np.array([-1.0, 0.0], np.float32)


class AvoiderAgent:
    """The privileged avoider (`dclpp_dist.sim.avoider`): it ignores the scan and reads the true
    robot and obstacle states from `env`'s world at every step."""

    def __init__(self, env, avoider=None) -> None:
        from dclpp_dist.sim.avoider import Avoider

        self.env = env
        self.avoider = avoider or Avoider()

    def reset(self, task_seed: int = 0) -> None:
        pass

    def views(self):
        """(RobotView, ObstacleView) of the env's current state."""
        from dclpp_dist.sim.avoider import ObstacleView, RobotView

        env, s = self.env, self.env.scenario_config
        world, layout = env.world, env.layout
        centres, velocities, radii = world.obstacle_states()
        robot = RobotView(
            pose=world.robot_pose,
            velocity=world.robot_velocity,
            goal=(float(layout.goal[0]), float(layout.goal[1])),
            accel_v_mps2=layout.accel_v_mps2,
            accel_omega_radps2=layout.accel_omega_radps2,
            v_max_mps=s.v_max_mps,
            omega_max_radps=s.omega_max_radps,
            half_length_m=s.robot_half_length_m,
            half_width_m=s.robot_half_width_m,
            step_time_s=s.step_time_s,
            world_size_m=s.world_size_m,
            goal_threshold_m=s.goal_threshold_m,
        )
        return robot, ObstacleView(centres, velocities, radii)

    def act(self, points, state):
        return self.avoider.act(*self.views())


def make_baseline_agent(name: str, cfg: Config, env=None) -> Agent:
    """The baseline agent `name` (one of BASELINES); the avoider needs the `NavEnv` it plays."""
    if name == "pid":
        from dclpp_dist.sim.expert import PIDExpert

        return ExpertAgent(PIDExpert(dt_s=cfg.scenario.step_time_s))
    if name == "avoider":
        if env is None:
            raise ValueError("the privileged avoider reads the true state of the env it plays")
        return AvoiderAgent(env)
    if name == "random":
        return RandomAgent()
    if name == "still":
        return StillAgent()
    raise UserError(f"unknown baseline {name!r} (choose from {', '.join(BASELINES)})")


def as_agent(policy_or_expert) -> Agent:
    """A Policy (has `load_weights`) or a PIDExpert (has `act(state)`) as an `Agent`."""
    if isinstance(
        policy_or_expert,
        (PolicyAgent, EmptyScanAgent, ExpertAgent, RandomAgent, StillAgent, AvoiderAgent),
    ):
        return policy_or_expert
    if hasattr(policy_or_expert, "load_weights"):
        return PolicyAgent(policy_or_expert)
    return ExpertAgent(policy_or_expert)


def run_episode(
    env, policy_or_expert, task, on_step: Callable[[Any], None] | None = None
) -> dict[str, Any]:
    """Play `task` (a TaskSpec or seed) to its end; returns `env.episode_summary()`.

    `on_step(env)` is called after the reset and after every step (the renderer records frames).
    """
    import torch

    agent = as_agent(policy_or_expert)
    td = env.reset_task(task)
    agent.reset(int(env.episode_summary()["task_seed"]))
    if on_step is not None:
        on_step(env)
    while True:
        action = agent.act(td["points"].numpy(), td["state"].numpy())
        td.set("action", torch.as_tensor(action, dtype=torch.float32))
        nxt = env.step(td)["next"]
        if on_step is not None:
            on_step(env)
        if bool(nxt["done"]):
            return dict(env.episode_summary())
        td = nxt.select("points", "state").clone(recurse=False)


# --------------------------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class LoadedCheckpoint:
    """A checkpoint checked for evaluation: its config, policy weights and result meta."""

    path: Path
    config: Config
    weights: Any
    """`dclpp_dist.learning.learner.PolicyWeights`."""
    meta: dict[str, Any]


def _run_dir_variant(checkpoint_path: Path) -> str | None:
    """The variant in `<run_dir>/config.json` beside the checkpoints folder, if there is one."""
    config_json = checkpoint_path.parent.parent / "config.json"
    try:
        return json.loads(config_json.read_text())["observation"]["variant"]
    except (OSError, ValueError, KeyError, TypeError):
        return None


def load_for_evaluation(path: str | Path, expected_variant: str | None = None) -> LoadedCheckpoint:
    """The checkpoint at `path`, its policy loaded once to prove it fits; UserError otherwise."""
    import numpy as np

    from dclpp_dist.learning.checkpoint import load_checkpoint
    from dclpp_dist.learning.learner import PolicyWeights

    p = Path(path)
    expected = expected_variant or _run_dir_variant(p)
    data = load_checkpoint(p, expected_variant=expected)
    missing = [k for k in _POLICY_KEYS if k not in data]
    if missing:
        raise UserError(f"{p}: checkpoint has no policy to evaluate (missing {', '.join(missing)})")
    if not isinstance(data["config"], dict):
        raise UserError(f"{p}: checkpoint config is not a mapping")
    try:
        cfg = config_from_dict(data["config"])
    except UserError as exc:
        raise UserError(f"{p}: {exc}") from None
    if cfg.observation.variant != data["variant"]:
        raise UserError(
            f"{p}: checkpoint says variant {data['variant']!r} but its config says "
            f"{cfg.observation.variant!r}"
        )
    policy = data["policy"]
    if not isinstance(policy, dict):
        raise UserError(f"{p}: checkpoint policy is not a dict of tensors")
    try:
        arrays = {
            str(k): np.asarray(v.numpy() if hasattr(v, "numpy") else v, dtype=np.float32)
            for k, v in policy.items()
        }
        weights = PolicyWeights(int(data["policy_version"]), float(data["motion_lambda"]), arrays)
    except (TypeError, ValueError) as exc:
        raise UserError(f"{p}: checkpoint policy is unreadable ({exc})") from None
    make_policy(cfg, weights, source=p)
    meta = {
        "env_steps": int(data["env_steps"]),
        "variant": str(data["variant"]),
        "run_seed": int(cfg.run.seed),
        "run_id": cfg.run.run_id,
        "policy_version": weights.version,
        "motion_lambda": weights.motion_lambda,
        "max_steps": cfg.scenario.max_steps,
        "deterministic": True,
    }
    return LoadedCheckpoint(path=p, config=cfg, weights=weights, meta=meta)


def make_policy(cfg: Config, weights, source: str | Path = "weights"):
    """A `Policy` of the config's model and variant holding `weights`; UserError if they do not fit."""
    from dclpp_dist.learning.policy import Policy

    policy = Policy(cfg.model, cfg.observation.variant)
    try:
        policy.load_weights(weights)
    except ValueError as exc:
        raise UserError(f"{source}: policy does not match its config ({str(exc)[:200]})") from None
    return policy


# ------------------------------------------------------------------------------------- workers

_WORKER: dict[str, Any] = {}


def _init_worker(
    config_dict: dict[str, Any],
    checkpoint_path: str | None,
    baseline: str = "pid",
    empty_scan: bool = False,
) -> None:
    """Spawned worker: one torch thread, one NavEnv, the checkpoint's policy or a baseline."""
    # A raising initializer makes Pool respawn workers forever: keep the error for _run_task.
    try:
        _build_worker(config_dict, checkpoint_path, baseline, empty_scan)
    except BaseException as exc:  # noqa: BLE001 -- re-raised in the first task
        _WORKER["error"] = exc


def _build_worker(
    config_dict: dict[str, Any],
    checkpoint_path: str | None,
    baseline: str = "pid",
    empty_scan: bool = False,
) -> None:
    for key, value in _WORKER_ENV.items():
        os.environ.setdefault(key, value)
    import torch

    torch.set_num_threads(1)
    from dclpp_dist.sim.env import NavEnv

    cfg = config_from_dict(config_dict)
    _WORKER["env"] = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    if checkpoint_path is None:
        _WORKER["agent"] = make_baseline_agent(baseline, cfg, _WORKER["env"])
    else:
        loaded = load_for_evaluation(checkpoint_path)
        _WORKER["agent"] = PolicyAgent(make_policy(loaded.config, loaded.weights, checkpoint_path))
    if empty_scan:
        _WORKER["agent"] = EmptyScanAgent(_WORKER["agent"], _WORKER["env"].empty_points())


def _run_task(task) -> dict[str, Any]:
    if "error" in _WORKER:
        raise _WORKER["error"]
    return run_episode(_WORKER["env"], _WORKER["agent"], task)


@contextlib.contextmanager
def _worker_environment() -> Iterator[None]:
    """Children inherit one-thread BLAS settings (they must be set before numpy is imported)."""
    saved = {k: os.environ.get(k) for k in _WORKER_ENV}
    os.environ.update(_WORKER_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def play_tasks(
    cfg: Config,
    checkpoint_path: str | Path | None,
    tasks: Sequence,
    workers: int,
    progress: Progress | None = None,
    label: str = "",
    baseline: str = "pid",
    empty_scan: bool = False,
) -> list[dict[str, Any]]:
    """Episode summaries of `tasks` (sorted by task seed), played in `workers` spawned processes.

    `checkpoint_path` None plays the `baseline` agent; `empty_scan` shows the agent only empty
    bins (`EmptyScanAgent`). Every worker builds its own world.
    """
    from dclpp_dist.evaluation.metrics import outcome

    tasks = list(tasks)
    n_workers = max(1, min(int(workers), len(tasks)))
    ckpt = None if checkpoint_path is None else str(checkpoint_path)
    summaries: list[dict[str, Any]] = []
    successes = 0
    ctx = multiprocessing.get_context("spawn")
    with _worker_environment():
        pool = ctx.Pool(
            n_workers,
            initializer=_init_worker,
            initargs=(cfg.to_dict(), ckpt, baseline, bool(empty_scan)),
        )
    try:
        for summary in pool.imap_unordered(_run_task, tasks):
            summaries.append(summary)
            successes += outcome(summary) == "success"
            if progress is not None:
                progress(label, len(summaries), len(tasks), successes)
        pool.close()
    finally:
        pool.terminate()
        pool.join()
    return sorted(summaries, key=lambda s: int(s["task_seed"]))


def select_tasks(n_tasks: int) -> list:
    """The first `n_tasks` of the 100 validation tasks (UserError outside 1..100)."""
    from dclpp_dist.sim.env import validation_tasks

    tasks = validation_tasks()
    if not 1 <= int(n_tasks) <= len(tasks):
        raise UserError(f"--tasks must be in 1..{len(tasks)} (got {n_tasks})")
    return tasks[: int(n_tasks)]


# ------------------------------------------------------------------------------- entry points


def evaluate_checkpoint(
    path: str | Path,
    tasks: int = 100,
    workers: int | None = None,
    progress: Progress | None = None,
    expected_variant: str | None = None,
    write: bool = True,
    empty_scan: bool = False,
    force: bool = False,
) -> dict[str, Any]:
    """Evaluate one checkpoint; writes `<checkpoint>.eval.json/.csv` (`.eval.Ntasks.*` on N < 100
    tasks) and returns the document. An existing evaluation on as many tasks is a UserError,
    checked before playing, unless `force` replaces it.

    `empty_scan`: the policy sees only empty bins (an ablation, never written: `write` False).
    """
    from dclpp_dist.evaluation.eval_results import (
        eval_json_path,
        read_eval_results,
        refuse_replacing,
        write_eval_results,
    )
    from dclpp_dist.evaluation.metrics import summarize_episodes

    if empty_scan and write:
        raise UserError(
            "an empty-scan evaluation is not written beside the checkpoint (use write=False)"
        )
    task_list = select_tasks(tasks)
    loaded = load_for_evaluation(path, expected_variant)
    target = eval_json_path(loaded.path, len(task_list))
    if write and not force:
        refuse_replacing(target, loaded.path.name, len(task_list))
    summaries = play_tasks(
        loaded.config,
        loaded.path,
        task_list,
        workers or default_workers(),
        progress,
        label=loaded.path.name,
        empty_scan=empty_scan,
    )
    if not write:
        return {
            **loaded.meta,
            "empty_scan": bool(empty_scan),
            "checkpoint": loaded.path.name,
            "n_tasks": len(summaries),
            "metrics": summarize_episodes(summaries),
            "episodes": summaries,
        }
    from dclpp_dist.provenance import provenance

    write_eval_results(loaded.path, {**loaded.meta, **provenance()}, summaries, overwrite=force)
    return read_eval_results(target)


def evaluate_expert(
    cfg: Config, tasks: int = 100, workers: int | None = None, progress: Progress | None = None
) -> dict[str, Any]:
    """The PID expert on the validation tasks under `cfg.scenario`; returns a result document."""
    return evaluate_baseline(cfg, "pid", tasks, workers, progress)


def evaluate_baseline(
    cfg: Config,
    name: str,
    tasks: int = 100,
    workers: int | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """A baseline agent (pid, avoider, random, still) on the validation tasks; returns a result
    document."""
    from dclpp_dist.evaluation.metrics import summarize_episodes

    if name not in BASELINES:
        raise UserError(f"unknown baseline {name!r} (choose from {', '.join(BASELINES)})")
    label = BASELINES[name]
    summaries = play_tasks(
        cfg,
        None,
        select_tasks(tasks),
        workers or default_workers(),
        progress,
        label=label,
        baseline=name,
    )
    from dclpp_dist.provenance import provenance

    return {
        **provenance(),
        "agent": label,
        "baseline": name,
        "n_tasks": len(summaries),
        "max_steps": cfg.scenario.max_steps,
        "deterministic": name != "random",
        "seeded_per_task": True,
        "metrics": summarize_episodes(summaries),
        "episodes": summaries,
    }


def is_evaluated(checkpoint_path: str | Path, tasks: int) -> bool:
    """Whether a readable evaluation of this checkpoint on `tasks` tasks exists beside it."""
    from dclpp_dist.evaluation.eval_results import eval_json_path, read_eval_results

    json_path = eval_json_path(checkpoint_path, tasks)
    if not json_path.is_file():
        return False
    try:
        doc = read_eval_results(json_path)
    except UserError:
        return False
    return doc["n_tasks"] == int(tasks) and doc["checkpoint"] == Path(checkpoint_path).name


def resolve_run_dir(path: str | Path) -> Path:
    """A run directory, or its `checkpoints/` folder, as the run directory."""
    from dclpp_dist.learning.checkpoint import CHECKPOINT_DIR

    p = Path(path)
    if p.name == CHECKPOINT_DIR and not (p / CHECKPOINT_DIR).is_dir():
        return p.parent
    return p


def pending_checkpoints(run_dir: str | Path, tasks: int, force: bool = False) -> list[Path]:
    """The run's checkpoints without an evaluation on `tasks` tasks (all of them with `force`)."""
    from dclpp_dist.learning.checkpoint import list_checkpoints

    found = list_checkpoints(resolve_run_dir(run_dir))
    return found if force else [c for c in found if not is_evaluated(c, tasks)]


def evaluate_run(
    run_dir: str | Path,
    tasks: int = 100,
    workers: int | None = None,
    progress: Progress | None = None,
    force: bool = False,
) -> list[dict[str, Any]]:
    """Evaluate every not yet evaluated checkpoint of a run, oldest first; returns the documents."""
    return [
        evaluate_checkpoint(c, tasks, workers, progress, force=force)
        for c in pending_checkpoints(run_dir, tasks, force)
    ]


__all__ = [
    "Agent",
    "BASELINES",
    "EmptyScanAgent",
    "ExpertAgent",
    "LoadedCheckpoint",
    "PolicyAgent",
    "RandomAgent",
    "StillAgent",
    "as_agent",
    "default_workers",
    "evaluate_baseline",
    "evaluate_checkpoint",
    "evaluate_expert",
    "evaluate_run",
    "make_baseline_agent",
    "is_evaluated",
    "load_for_evaluation",
    "make_policy",
    "pending_checkpoints",
    "play_tasks",
    "resolve_run_dir",
    "run_episode",
    "select_tasks",
]
