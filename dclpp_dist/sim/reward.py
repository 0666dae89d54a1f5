"""Reward and terminal events of the navigation task (§III-D, §IV-A).

Pure: floats and booleans in, floats and booleans out. A nonterminal step earns twice the decrease
in goal distance; a terminal step earns +10 on arrival, -10 on collision or on leaving the world,
instead of the progress term (the paper: "Nonterminal reward is twice the decrease in goal
distance; terminal rewards are +10 ... and -10 ..."). Arrival needs goal distance < threshold
*without* collision, so a step that both collides and reaches the goal is a collision. Reaching
the step limit is not terminal (`truncated`), and that step earns its progress reward.
"""

from __future__ import annotations

from dataclasses import dataclass

PROGRESS_GAIN = 2.0
"""Reward per metre of goal-distance decrease."""
ARRIVAL_REWARD = 10.0
"""Terminal reward for arriving."""
FAILURE_REWARD = -10.0
"""Terminal reward for colliding or leaving the world."""


@dataclass(frozen=True, slots=True)
class StepEvents:
    """What ended (or did not end) an episode at one step."""

    arrived: bool
    collided: bool
    left_world: bool
    truncated: bool

    @property
    def terminated(self) -> bool:
        """Arrival, collision or leaving the world: the MDP ends (no bootstrap)."""
        return self.arrived or self.collided or self.left_world

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated


def inside_world(x: float, y: float, world_size_m: float) -> bool:
    """Whether the robot centre (x, y) [m] lies in the closed square [0, W] x [0, W]."""
    return 0.0 <= x <= world_size_m and 0.0 <= y <= world_size_m


def step_events(
    goal_distance_m: float,
    collided: bool,
    x: float,
    y: float,
    *,
    world_size_m: float,
    goal_threshold_m: float,
    step_count: int,
    max_steps: int,
) -> StepEvents:
    """The events after a step that left the robot at (x, y), `step_count` steps in."""
    left = not inside_world(x, y, world_size_m)
    arrived = goal_distance_m < goal_threshold_m and not collided
    terminated = arrived or collided or left
    truncated = (not terminated) and step_count >= max_steps
    return StepEvents(
        arrived=arrived, collided=bool(collided), left_world=left, truncated=truncated
    )


def progress_reward(previous_goal_distance_m: float, goal_distance_m: float) -> float:
    """2 x (decrease in goal distance) [m]; negative when the robot moved away."""
    return PROGRESS_GAIN * (previous_goal_distance_m - goal_distance_m)


def step_reward(
    previous_goal_distance_m: float, goal_distance_m: float, events: StepEvents
) -> float:
    """Reward of one step: the terminal reward on a terminal step, else the progress reward."""
    if events.collided or events.left_world:
        return FAILURE_REWARD
    if events.arrived:
        return ARRIVAL_REWARD
    return progress_reward(previous_goal_distance_m, goal_distance_m)


__all__ = [
    "ARRIVAL_REWARD",
    "FAILURE_REWARD",
    "PROGRESS_GAIN",
    "StepEvents",
    "inside_world",
    "progress_reward",
    "step_events",
    "step_reward",
]
