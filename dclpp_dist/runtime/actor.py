"""Actor core: one environment, driven by the PID expert or the newest policy, cut into chunks.

No transport and no processes here: weights arrive through `on_weights`, chunks leave as return
values of `step`. The same object runs inside an actor process (`runtime/actor_node.py`) and in
serial mode.

    actor = Actor(env, policy, PIDExpert(), actor_id=0, chunk_transitions=50, seed=1)
    for _ in range(1000):
        chunk = actor.step()
        if chunk is not None:
            send(chunk)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import torch
from tensordict import TensorDict

PID_POLICY_VERSION = -1
"""Policy version recorded for transitions produced by the PID expert."""

EPISODE_FIELDS = ("arrived", "collided", "left_world", "truncated")


class Expert(Protocol):
    def act(self, state: np.ndarray) -> np.ndarray: ...

    def reset(self) -> None: ...


class ActingPolicy(Protocol):
    version: int

    def act(
        self,
        points: np.ndarray,
        state: np.ndarray,
        deterministic: bool,
        generator: torch.Generator | None = None,
    ) -> np.ndarray: ...

    def load_weights(self, weights: Any) -> None: ...


@dataclass
class Chunk:
    """`T` consecutive transitions of one actor, with the episodes that ended inside them."""

    actor_id: int
    first_transition_index: int
    """Index of the first transition in this actor incarnation's stream (for loss counting)."""
    arrays: dict[str, np.ndarray]
    """points, state, action, next_points, next_state, reward, terminated, truncated,
    policy_version; leading dimension T."""
    episodes: list[dict[str, Any]] = field(default_factory=list)
    """One summary per episode that ended in this chunk (env.episode_summary())."""
    policy_epoch: int = 0
    """Learner epoch of the weights behind every policy transition of this chunk."""

    @property
    def length(self) -> int:
        return int(self.arrays["reward"].shape[0])


class Actor:
    """Steps one NavEnv with the expert (warm start) or the policy, emitting `Chunk`s."""

    def __init__(
        self,
        env,
        policy: ActingPolicy,
        expert: Expert,
        *,
        actor_id: int,
        chunk_transitions: int,
        seed: int,
    ):
        self.env = env
        self.policy = policy
        self.expert = expert
        self.actor_id = actor_id
        self.chunk_transitions = chunk_transitions
        self.generator = torch.Generator().manual_seed(seed)
        self.has_weights = False
        self.policy_epoch = 0
        """Learner epoch (lineage) of the weights in use."""
        self.warm_start_done = False
        self.mode = "pid"
        self.env_steps = 0
        self.episodes = 0
        self.transitions_emitted = 0
        points_shape = tuple(env.observation_spec["points"].shape)
        state_shape = tuple(env.observation_spec["state"].shape)
        t = chunk_transitions
        self._buffer = {
            "points": np.zeros((t, *points_shape), np.float32),
            "state": np.zeros((t, *state_shape), np.float32),
            "action": np.zeros((t, 2), np.float32),
            "next_points": np.zeros((t, *points_shape), np.float32),
            "next_state": np.zeros((t, *state_shape), np.float32),
            "reward": np.zeros((t,), np.float32),
            "terminated": np.zeros((t,), bool),
            "truncated": np.zeros((t,), bool),
            "policy_version": np.zeros((t,), np.int64),
        }
        self._filled = 0
        self._ended: list[dict[str, Any]] = []
        self._obs = self._reset()

    @property
    def policy_version(self) -> int:
        """Version of the weights in use; -1 before any weights arrived."""
        return int(self.policy.version) if self.has_weights else PID_POLICY_VERSION

    def on_weights(
        self, weights: Any, warm_start_done: bool, switch_lineage: bool = False
    ) -> Chunk | None:
        """Adopt weights newer by (epoch, version); the mode switches at the next episode start.

        A higher epoch (a resumed learner) wins even with a lower version. `switch_lineage`:
        the caller knows `weights.epoch` is the live learner's, so a lower epoch wins too (the
        newer version within one lineage still rules). Returns the partial chunk cut when the
        epoch changes, so that every chunk holds one lineage (send it).
        """
        self.warm_start_done = self.warm_start_done or warm_start_done
        epoch = int(getattr(weights, "epoch", 0))
        if self.has_weights:
            if epoch == self.policy_epoch:
                if weights.version <= self.policy.version:
                    return None
            elif epoch < self.policy_epoch and not switch_lineage:
                return None
        cut = self.flush() if self.has_weights and epoch != self.policy_epoch else None
        self.policy.load_weights(weights)
        self.has_weights = True
        self.policy_epoch = epoch
        return cut

    def _reset(self) -> TensorDict:
        self.mode = "policy" if (self.warm_start_done and self.has_weights) else "pid"
        self.expert.reset()
        return self.env.reset()

    def _action(self, points: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, int]:
        if self.mode == "pid":
            return np.asarray(self.expert.act(state), np.float32), PID_POLICY_VERSION
        action = self.policy.act(points, state, deterministic=False, generator=self.generator)
        return np.asarray(action, np.float32), int(self.policy.version)

    def step(self) -> Chunk | None:
        """One environment step; returns a full chunk when this step completed one."""
        td = self._obs
        points = td["points"].numpy()
        state = td["state"].numpy()
        action, version = self._action(points, state)
        td.set("action", torch.from_numpy(action))
        nxt = self.env.step(td)["next"]
        i = self._filled
        b = self._buffer
        b["points"][i] = points
        b["state"][i] = state
        b["action"][i] = action
        b["next_points"][i] = nxt["points"].numpy()
        b["next_state"][i] = nxt["state"].numpy()
        b["reward"][i] = float(nxt["reward"])
        terminated = bool(nxt["terminated"])
        truncated = bool(nxt["truncated"])
        b["terminated"][i] = terminated
        b["truncated"][i] = truncated
        b["policy_version"][i] = version
        self._filled += 1
        self.env_steps += 1
        if terminated or truncated:
            summary = dict(self.env.episode_summary())
            summary["mode"] = self.mode
            summary["policy_version"] = version
            self._ended.append(summary)
            self.episodes += 1
            self._obs = self._reset()
        else:
            self._obs = nxt.select("points", "state").clone(recurse=False)
        if self._filled == self.chunk_transitions:
            return self.flush()
        return None

    def flush(self) -> Chunk | None:
        """The transitions collected so far as a chunk (None when there are none)."""
        if self._filled == 0:
            return None
        n = self._filled
        chunk = Chunk(
            actor_id=self.actor_id,
            first_transition_index=self.transitions_emitted,
            arrays={k: v[:n].copy() for k, v in self._buffer.items()},
            episodes=self._ended,
            policy_epoch=self.policy_epoch,
        )
        self.transitions_emitted += n
        self._filled = 0
        self._ended = []
        return chunk
