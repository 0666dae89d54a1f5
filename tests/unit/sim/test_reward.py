import pytest
from hypothesis import given
from hypothesis import strategies as st

from dclpp_dist.sim.reward import (
    ARRIVAL_REWARD,
    FAILURE_REWARD,
    StepEvents,
    inside_world,
    progress_reward,
    step_events,
    step_reward,
)

W = 20.0


def events(d=5.0, collided=False, x=10.0, y=10.0, step=1, max_steps=400):
    return step_events(
        d,
        collided,
        x,
        y,
        world_size_m=W,
        goal_threshold_m=0.2,
        step_count=step,
        max_steps=max_steps,
    )


def test_progress_reward_is_twice_the_decrease_in_goal_distance():
    assert progress_reward(5.0, 4.75) == pytest.approx(0.5)
    assert progress_reward(5.0, 5.1) == pytest.approx(-0.2)
    assert progress_reward(3.0, 3.0) == 0.0


def test_nonterminal_step_earns_progress():
    e = events(d=4.9)
    assert not e.terminated and not e.truncated and not e.done
    assert step_reward(5.0, 4.9, e) == pytest.approx(0.2)


def test_arrival_below_threshold_earns_plus_ten_instead_of_progress():
    e = events(d=0.19)
    assert e.arrived and e.terminated and not e.truncated
    assert step_reward(0.3, 0.19, e) == ARRIVAL_REWARD == 10.0


def test_arrival_threshold_is_strict():
    assert not events(d=0.2).arrived


def test_collision_earns_minus_ten_and_beats_arrival():
    e = events(d=0.1, collided=True)
    assert e.collided and not e.arrived and e.terminated
    assert step_reward(0.3, 0.1, e) == FAILURE_REWARD == -10.0


@pytest.mark.parametrize("x, y", [(-0.01, 5.0), (20.01, 5.0), (5.0, -0.5), (5.0, 21.0)])
def test_leaving_the_world_earns_minus_ten(x, y):
    e = events(x=x, y=y)
    assert e.left_world and e.terminated and not e.arrived
    assert step_reward(5.0, 4.0, e) == -10.0


def test_border_is_inside():
    assert inside_world(0.0, 20.0, W) and not inside_world(0.0, 20.000001, W)


def test_step_limit_truncates_without_terminating_and_keeps_progress():
    e = events(d=4.0, step=400)
    assert e.truncated and not e.terminated and e.done
    assert step_reward(4.5, 4.0, e) == pytest.approx(1.0)
    assert not events(d=4.0, step=399).truncated


def test_a_terminal_event_on_the_last_step_is_not_truncation():
    e = events(d=0.1, step=400)
    assert e.arrived and not e.truncated


@given(
    st.floats(0, 30),
    st.floats(0, 30),
    st.booleans(),
    st.floats(-5, 25),
    st.floats(-5, 25),
    st.integers(1, 500),
)
def test_events_are_consistent(d_prev, d, collided, x, y, step):
    e = events(d=d, collided=collided, x=x, y=y, step=step)
    assert not (e.terminated and e.truncated)
    assert not (e.arrived and e.collided)
    r = step_reward(d_prev, d, e)
    if e.terminated:
        assert r in (10.0, -10.0)
    else:
        assert r == pytest.approx(2 * (d_prev - d))


def test_step_events_dataclass_done():
    assert StepEvents(False, False, False, True).done
    assert not StepEvents(False, False, False, False).done
