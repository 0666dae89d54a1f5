import math

import numpy as np
import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st

from dclpp_dist.config import ObservationConfig, ScenarioConfig
from dclpp_dist.sim.expert import PIDExpert


def state(d=5.0, phi=0.0, v=0.0, w=0.0, a_v=2.0, a_w=2.0):
    return np.array([d, phi, v, w, 1.0, math.pi, a_v, a_w], dtype=np.float32)


def test_facing_the_goal_drives_forward_without_turning():
    a = PIDExpert().act(state(d=5.0, phi=0.0))
    assert a[0] == pytest.approx(1.0) and a[1] == pytest.approx(0.0)


def test_turns_toward_the_goal_in_place_when_it_is_behind():
    left = PIDExpert().act(state(phi=2.5))
    right = PIDExpert().act(state(phi=-2.5))
    assert left[1] > 0 > right[1]
    assert left[0] == pytest.approx(-1.0) and right[0] == pytest.approx(-1.0)  # v target 0


def test_turn_rate_respects_the_braking_curve():
    # |phi| = 0.5 rad with a_w = 0.5 rad/s^2: at most sqrt(2 * 0.5 * 0.5) rad/s (P alone: 1.25).
    a = PIDExpert().act(state(phi=0.5, a_w=0.5))
    assert a[1] * math.pi == pytest.approx(math.sqrt(0.5), rel=1e-5)


def test_slows_down_near_the_goal():
    a = PIDExpert().act(state(d=0.1, a_v=0.5))
    v = (a[0] + 1) / 2
    assert v == pytest.approx(math.sqrt(2 * 0.5 * 0.1), rel=1e-5)


def test_reset_clears_the_derivative_history():
    e = PIDExpert(ki=0.0)
    first = e.act(state(phi=0.3))
    e.act(state(phi=-0.3))
    e.reset()
    assert np.array_equal(e.act(state(phi=0.3)), first)


@given(
    st.floats(0, 30),
    st.floats(-math.pi, math.pi),
    st.floats(0.5, 5),
    st.floats(math.pi / 6, 2 * math.pi),
)
def test_actions_are_normalised(d, phi, a_v, a_w):
    a = PIDExpert().act(state(d=d, phi=phi, a_v=a_v, a_w=a_w))
    assert a.shape == (2,) and a.dtype == np.float32
    assert np.all(a >= -1) and np.all(a <= 1)


def test_pid_reaches_the_goal_in_an_empty_world():
    from dclpp_dist.sim.env import NavEnv

    scenario = ScenarioConfig(
        n_obstacles=0, n_obstacles_consider_robot=0, max_start_goal_distance_m=4.0
    )
    env = NavEnv(scenario, ObservationConfig(variant="b0"))
    expert = PIDExpert()
    for seed in range(1, 21):
        td = env.reset_task(seed)
        expert.reset()
        while True:
            td.set("action", torch.from_numpy(expert.act(td["state"].numpy())))
            nxt = env.step(td)["next"]
            if bool(nxt["done"]):
                break
            td = nxt
        summary = env.episode_summary()
        assert summary["arrived"], (seed, summary)
        assert float(nxt["reward"]) == 10.0
