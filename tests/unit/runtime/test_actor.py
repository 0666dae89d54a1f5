"""Actor core over a fake env and a fake policy: chunks, warm start, weights lineage."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch
from tensordict import TensorDict

from dclpp_dist.runtime.actor import PID_POLICY_VERSION, Actor


class FakeEnv:
    """Episodes of `length` steps; points/state are the step counter."""

    def __init__(self, length: int = 4):
        self.length = length
        self.t = 0
        self.observation_spec = {"points": torch.zeros(3, 2), "state": torch.zeros(8)}

    def _obs(self) -> TensorDict:
        return TensorDict(
            {"points": torch.full((3, 2), float(self.t)), "state": torch.full((8,), float(self.t))},
            batch_size=[],
        )

    def reset(self) -> TensorDict:
        self.t = 0
        return self._obs()

    def step(self, td: TensorDict) -> TensorDict:
        self.t += 1
        nxt = self._obs()
        nxt["reward"] = torch.tensor(1.0)
        nxt["terminated"] = torch.tensor(self.t >= self.length)
        nxt["truncated"] = torch.tensor(False)
        return td.set("next", nxt)

    def episode_summary(self) -> dict:
        return {"arrived": True, "length": self.t}


class FakePolicy:
    def __init__(self) -> None:
        self.version = None
        self.loaded: list[int] = []

    def act(self, points, state, deterministic, generator=None):
        return np.array([0.5, -0.5], np.float32)

    def load_weights(self, w) -> None:
        self.version = int(w.version)
        self.loaded.append(self.version)


class FakeExpert:
    def act(self, state):
        return np.array([0.1, 0.1], np.float32)

    def reset(self) -> None:
        pass


def weights(version: int, epoch: int = 0):
    return SimpleNamespace(version=version, epoch=epoch, motion_lambda=0.0, arrays={})


def make_actor(chunk: int = 5) -> Actor:
    return Actor(FakeEnv(), FakePolicy(), FakeExpert(), actor_id=3, chunk_transitions=chunk, seed=1)


def test_chunks_are_cut_every_t_steps_with_consecutive_indices():
    actor = make_actor(chunk=5)
    chunks = [c for _ in range(12) if (c := actor.step()) is not None]
    assert [c.first_transition_index for c in chunks] == [0, 5]
    assert all(c.length == 5 and c.actor_id == 3 for c in chunks)
    rest = actor.flush()
    assert rest.first_transition_index == 10 and rest.length == 2
    assert actor.flush() is None
    # Two episodes of 4 steps ended in the first 10 steps.
    assert sum(len(c.episodes) for c in chunks) == 2
    assert (chunks[0].arrays["policy_version"] == PID_POLICY_VERSION).all()


def test_policy_takes_over_only_after_warm_start_at_an_episode_start():
    actor = make_actor()
    actor.on_weights(weights(1), warm_start_done=False)
    for _ in range(4):
        actor.step()
    assert actor.mode == "pid"  # weights but warm start not over
    actor.on_weights(weights(2), warm_start_done=True)
    actor.step()
    assert actor.mode == "pid"  # mid-episode: the switch waits for the next reset
    for _ in range(3):
        actor.step()
    assert actor.mode == "policy" and actor.policy_version == 2


def test_stale_or_equal_weights_are_ignored_within_a_lineage():
    actor = make_actor()
    actor.on_weights(weights(5, epoch=10), True)
    actor.on_weights(weights(5, epoch=10), True)
    actor.on_weights(weights(3, epoch=10), True)
    assert actor.policy.loaded == [5]
    assert actor.policy_version == 5 and actor.policy_epoch == 10


def test_a_resumed_learner_lineage_wins_with_lower_versions():
    actor = make_actor(chunk=50)
    actor.on_weights(weights(900, epoch=10), True)
    for _ in range(7):
        actor.step()
    cut = actor.on_weights(weights(400, epoch=11), True)
    assert actor.policy_version == 400 and actor.policy_epoch == 11
    # The partial chunk of the old lineage is cut, so that every chunk has one epoch.
    assert cut is not None and cut.length == 7 and cut.policy_epoch == 10
    for _ in range(50):
        chunk = actor.step()
    assert chunk is not None and chunk.policy_epoch == 11
    assert chunk.first_transition_index == 7
    # A late message of the dead learner's lineage is ignored.
    assert actor.on_weights(weights(1000, epoch=10), True) is None
    assert actor.policy_version == 400 and actor.policy.loaded == [900, 400]


def test_first_weights_cut_nothing():
    actor = make_actor()
    actor.step()
    assert actor.on_weights(weights(1, epoch=7), False) is None
