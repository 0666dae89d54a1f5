"""The learning tests that can fail: the serial trainer learns to reach goals in an empty world
(below), and to use its scan among obstacles (`test_serial_trainer_learns_to_use_its_scan_...`).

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

from dclpp_dist.config import load_config
from dclpp_dist.evaluation.evaluate import (
    evaluate_checkpoint,
    play_tasks,
    run_episode,
    select_tasks,
)
from dclpp_dist.evaluation.metrics import OUTCOMES, outcome
from dclpp_dist.learning.checkpoint import list_checkpoints
from dclpp_dist.runtime.serial import run_serial
from dclpp_dist.sim.env import NavEnv, TaskSpec
from dclpp_dist.sim.expert import PIDExpert

pytestmark = pytest.mark.slow

N_TASKS = 20
RUN_SEED = 1
SCENARIO = [
    "scenario.n_obstacles=0",
    "scenario.n_obstacles_consider_robot=0",
    "scenario.min_start_goal_distance_m=2",
    "scenario.max_start_goal_distance_m=4",
    "scenario.max_steps=80",
]
BUDGET = [
    "run.env_steps=6000",
    "run.warmup_episodes=20",
    "sac.utd_ratio=0.5",
    "run.checkpoint_every_env_steps=6000",
    "replay.capacity=10000",
    # Publish by update count only, so that a run does not depend on the machine's speed.
    "transport.weights_every_updates=50",
    "transport.weights_every_s=1000000",
    f"run.seed={RUN_SEED}",
    "run.run_id=learning",
]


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
    random_rate = success_rate(
        [run_episode(env, RandomExpert(seed=i), t) for i, t in enumerate(tasks)]
    )
    expert_rate = success_rate(
        [run_episode(env, PIDExpert(dt_s=cfg.scenario.step_time_s), t) for t in tasks]
    )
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
    print(
        f"greedy {greedy_rate:.0%}, random {random_rate:.0%}, PID {expert_rate:.0%} on {N_TASKS} "
        f"tasks after {node.env_steps} env steps, {node.learner.updates} updates; steps {steps}"
    )
    assert greedy_rate >= 0.7, (
        f"greedy policy reaches {greedy_rate:.0%} of {N_TASKS} tasks "
        f"(random {random_rate:.0%}, PID {expert_rate:.0%}); steps {steps}"
    )


OBSTACLE_SEED = 1
OBSTACLE_TASKS = 30
OBSTACLE_SCENARIO = [
    "scenario.world_size_m=8",
    "scenario.n_obstacles=8",
    "scenario.n_obstacles_consider_robot=8",
    "scenario.speed_limits_mps=[0]",
    "scenario.min_start_goal_distance_m=2.5",
    "scenario.max_start_goal_distance_m=4",
    "scenario.min_start_clearance_m=0.3",
    "scenario.max_steps=80",
    "scenario.accel_v_min_mps2=2",
    "scenario.accel_omega_min_radps2=3.14",
    "observation.variant=e3",
]
OBSTACLE_BUDGET = [
    "run.env_steps=6000",
    "run.warmup_episodes=30",
    "sac.utd_ratio=0.5",
    "run.checkpoint_every_env_steps=6000",
    "replay.capacity=10000",
    "transport.weights_every_updates=50",
    "transport.weights_every_s=1000000",
    f"run.seed={OBSTACLE_SEED}",
    "run.run_id=learning_obstacles",
]


def rate(summaries, name: str) -> float:
    return sum(outcome(s) == name for s in summaries) / len(summaries)


def test_serial_trainer_learns_to_use_its_scan_among_obstacles(tmp_path, one_torch_thread):
    """Among static obstacles, the trained policy collides far less than with its scan emptied.

    Scenario: an 8 m world with 8 static obstacles (all obstacles treat the robot as an RVO
    neighbour, L = 0), starts >= 0.3 m clear, goals 2.5-4 m away, 80 steps (8 s), E3
    observation, per-episode accelerations drawn from [2, 5] m/s^2 and [3.14, 2 pi] rad/s^2 (the
    paper's lower ends, 0.5 and pi/6, leave too little time to steer round an obstacle). The PID
    expert, which ignores obstacles, collides on 40 % of the 30 tasks (validation seeds
    4,000,001-4,000,030, played with static obstacles). Networks and SAC hyper-parameters are the
    paper's. E3, not B0: faithful B0 (eq. 5 with the 1e-8 floor) met a non-finite critic
    optimiser state after 400 updates here, contacts drive the clearance to 0.

    Budget: 6000 env steps, the first 30 episodes by the PID expert, utd 0.5 (3076 updates),
    torch seeded as in the test above. The final checkpoint's greedy policy plays the 30 tasks
    with its real scan and with every bin replaced by an empty one (`empty_scan`: range_max
    along each bin's bearing). Measured (scan / empty bins, collision rate; wall time of the
    test on the loaded 2-core box):
    seed 1: 3 % / 60 % (235 s); seed 2: 0 % / 67 % (336 s); seed 3: 0 % / 50 % (543 s,
    during a load spike to ~8 on 2 cores; the budget is ~5 minutes on a less loaded box).
    Untrained policies (torch seeds 1, 2) give identical outcomes with and without the scan
    (47 % and 50 % collisions both ways): the gap is learnt, not an artefact of the ablation.

    What the short run learns is caution, not detours: with its scan the greedy policy reaches
    0-7 % of the goals and mostly times out or drifts out of the world (which the scan cannot
    see); with empty bins it drives on and hits the obstacles. No run tried learnt to beat its
    empty-scan self on success, so the test compares collisions: B0 in 12 obstacles (goals 2-4
    m, the paper's accelerations) reached 20 / 27 / 3 % with the scan against 10 / 27 / 17 %
    with empty bins at 4000 / 6000 / 8000 steps (600 s of training), B0 in 10 obstacles (goals
    3-4 m) 0 % both ways at 5000; all of them collided on 0 % with the scan.
    Thresholds: collisions with the scan <= 15 % (measured <= 3 %, margin >= 3 tasks), and with
    empty bins at least 30 points more (measured >= 50 points, margin >= 6 tasks); a policy that
    ignores its scan plays both evaluations identically and fails. PID collisions >= 30 %
    (measured 40 %, margin 3 tasks) keeps the scenario one where the scan matters.
    """
    cfg = load_config([], OBSTACLE_SCENARIO + OBSTACLE_BUDGET).checked()
    # Static obstacles, as in training: the validation seeds under the scenario's only L.
    limit = cfg.scenario.speed_limits_mps[0]
    tasks = [TaskSpec(t.seed, limit) for t in select_tasks(OBSTACLE_TASKS)]

    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    expert = [run_episode(env, PIDExpert(dt_s=cfg.scenario.step_time_s), t) for t in tasks]
    expert_collisions = rate(expert, "collision")
    assert expert_collisions >= 0.3, (
        f"the PID expert, blind to obstacles, collides on only "
        f"{expert_collisions:.0%}: the scan hardly matters"
    )

    torch.manual_seed(OBSTACLE_SEED)
    node = run_serial(cfg, tmp_path / "run", progress_every_s=30.0)
    assert node.env_steps == cfg.run.env_steps
    assert node.learner.updates >= cfg.sac.utd_ratio * cfg.run.env_steps

    final = list_checkpoints(tmp_path / "run")[-1]
    with_scan = play_tasks(cfg, final, tasks, workers=2)
    blind = play_tasks(cfg, final, tasks, workers=2, empty_scan=True)
    figures = "; ".join(
        f"{name}: " + ", ".join(f"{k} {rate(s, k):.0%}" for k in OUTCOMES)
        for name, s in (("scan", with_scan), ("empty bins", blind), ("PID", expert))
    )
    print(f"after {node.env_steps} env steps, {node.learner.updates} updates: {figures}")
    scan_collisions, blind_collisions = rate(with_scan, "collision"), rate(blind, "collision")
    assert scan_collisions <= 0.15, f"the policy collides on {scan_collisions:.0%}: {figures}"
    assert blind_collisions >= scan_collisions + 0.3, f"the scan makes little difference: {figures}"
