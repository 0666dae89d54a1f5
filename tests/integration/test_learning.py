"""The learning test that can fail: the serial trainer learns to reach goals in an empty world.

Scenario: no obstacles, goals 2-4 m from the start, 80 steps (8 s) per episode at 10 Hz with
v_max 1 m/s and the paper's per-episode acceleration limits, so a goal behind a slowly turning
robot needs most of the 8 s (the PID expert needs 24-51 steps on the 20 tasks; random actions
reach none). The networks, the loss and the SAC hyper-parameters are the paper's (batch 100,
learning rates 1e-4, gamma 0.99, tau 0.005, alpha 0.01).

Budget: 6000 environment steps, the first 20 episodes (about 750 steps) by the PID expert, at
sac.utd_ratio 0.5 (the rate limiter lets the learner run to the top of its absolute band,
replay.utd_error_buffer_updates = 100 above 0.5 x env steps: 3076 SAC updates; 90 % greedy
success with seed 1 after that change, 398 s on the loaded 2-core box). The whole test takes 130-160 s on this 2-core CPU, evaluation included; with
torch's generator seeded and weights published by update count, a seed gives the same result
on the same machine. Training seeds 1-5 reached 90, 85, 90, 90 and 95 % greedy success, random
actions 0 %, the PID expert 100 %. The budget spends its updates on fresh data rather than on
replays of old data: during development, utd 1 with 3000 steps ended at 80-95 %, and utd 2 with
2000 steps (4000 updates) was still at 15 % after 3500 updates.

The greedy (deterministic) policy of the final checkpoint is evaluated by `evaluate_checkpoint`
on the first 20 validation tasks (seeds 4,000,001-4,000,020, laid out under the checkpoint's
scenario) and must reach >= 70 %; uniform random actions on the same tasks must stay <= 20 %.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dclpp_dist.checkpoint import list_checkpoints
from dclpp_dist.config import load_config
from dclpp_dist.env import NavEnv
from dclpp_dist.evaluate import evaluate_checkpoint, run_episode, select_tasks
from dclpp_dist.expert import PIDExpert
from dclpp_dist.launch.serial import run_serial
from dclpp_dist.metrics import outcome

pytestmark = pytest.mark.slow

N_TASKS = 20
RUN_SEED = 1
SCENARIO = ["scenario.n_obstacles=0", "scenario.n_obstacles_consider_robot=0",
            "scenario.min_start_goal_distance_m=2", "scenario.max_start_goal_distance_m=4",
            "scenario.max_steps=80"]
BUDGET = ["run.env_steps=6000", "run.warmup_episodes=20", "sac.utd_ratio=0.5",
          "run.checkpoint_every_env_steps=6000", "replay.capacity=10000",
          # Publish by update count only, so that a run does not depend on the machine's speed.
          "transport.weights_every_updates=50", "transport.weights_every_s=1000000",
          f"run.seed={RUN_SEED}", "run.run_id=learning"]


class RandomExpert:
    """Uniform random actions in [-1, 1]^2, read from the state only (an `evaluate` expert)."""

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        pass

    def act(self, state) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, 2).astype(np.float32)


def success_rate(summaries) -> float:
    return sum(outcome(s) == "success" for s in summaries) / len(summaries)


@pytest.fixture
def one_torch_thread():
    """Small CPU updates are as fast on one thread, and steadier on a shared machine."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_serial_trainer_learns_to_reach_goals_in_an_empty_world(tmp_path, one_torch_thread):
    cfg = load_config([], SCENARIO + BUDGET).checked()
    tasks = select_tasks(N_TASKS)

    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    random_rate = success_rate([run_episode(env, RandomExpert(seed=i), t)
                                for i, t in enumerate(tasks)])
    expert_rate = success_rate([run_episode(env, PIDExpert(dt_s=cfg.scenario.step_time_s), t)
                                for t in tasks])
    assert random_rate <= 0.2, f"random actions reach {random_rate:.0%}: the task is too easy"
    assert expert_rate >= 0.9, f"the PID expert reaches only {expert_rate:.0%}: tasks unsolvable?"

    # The run's seed drives tasks and action noise; torch's global generator (network
    # initialisation, SAC noise, replay sampling) is seeded here for a reproducible test.
    torch.manual_seed(RUN_SEED)
    node = run_serial(cfg, tmp_path / "run", progress_every_s=30.0)
    assert node.env_steps == cfg.run.env_steps
    assert node.learner.updates >= cfg.sac.utd_ratio * cfg.run.env_steps

    final = list_checkpoints(tmp_path / "run")[-1]
    doc = evaluate_checkpoint(final, tasks=N_TASKS, workers=2, write=False)
    greedy_rate = success_rate(doc["episodes"])
    steps = [e["steps"] for e in doc["episodes"]]
    print(f"greedy {greedy_rate:.0%}, random {random_rate:.0%}, PID {expert_rate:.0%} on {N_TASKS} "
          f"tasks after {node.env_steps} env steps, {node.learner.updates} updates; steps {steps}")
    assert greedy_rate >= 0.7, (f"greedy policy reaches {greedy_rate:.0%} of {N_TASKS} tasks "
                                f"(random {random_rate:.0%}, PID {expert_rate:.0%}); steps {steps}")
