"""Privileged avoider: rollout dynamics equal the env's, hits are flagged, the planner avoids."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dclpp_dist.config import ObservationConfig, ScenarioConfig
from dclpp_dist.sim.avoider import (
    Avoider,
    AvoiderParams,
    ObstacleView,
    RobotView,
    candidates,
    rollout,
    rollout_clearance,
    score_candidates,
)
from dclpp_dist.sim.env import accel_bounded

PARAMS = AvoiderParams(margin_m=0.1)  # the hand cases below are computed with a 0.1 m margin
K = int(round(PARAMS.horizon_s / 0.1))


def robot_view(pose=(5.0, 10.0, 0.0), velocity=(0.0, 0.0), goal=(15.0, 10.0), accel=(5.0, 6.0)):
    return RobotView(
        pose=pose,
        velocity=velocity,
        goal=goal,
        accel_v_mps2=accel[0],
        accel_omega_radps2=accel[1],
        v_max_mps=1.0,
        omega_max_radps=math.pi,
        half_length_m=0.30,
        half_width_m=0.25,
        step_time_s=0.1,
        world_size_m=20.0,
        goal_threshold_m=0.2,
    )


def discs(*rows):
    """ObstacleView of (cx, cy, vx, vy, r) rows."""
    a = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return ObstacleView(a[:, :2], a[:, 2:4], a[:, 4])


# ------------------------------------------------------------------------------------- rollout


def test_rollout_hand_computed_acceleration_from_rest():
    robot = robot_view(pose=(1.0, 2.0, 0.0), accel=(0.5, 1.0))
    traj = rollout(robot, np.array([1.0]), np.array([0.0]), 3)
    # v grows 0.05 per step (a_v dt); x gains v dt with the new v.
    assert traj["v"][:, 0] == pytest.approx([0.05, 0.10, 0.15])
    assert traj["x"][:, 0] == pytest.approx([1.005, 1.015, 1.030])
    assert traj["y"][:, 0] == pytest.approx([2.0, 2.0, 2.0])
    # Forward Euler on the previous yaw: the first step's turn does not bend the first move.
    turn = rollout(robot_view(pose=(0.0, 0.0, 0.0), velocity=(1.0, 0.0)), [1.0], [1.0], 2)
    assert turn["w"][:, 0] == pytest.approx([0.6, 1.0])
    assert turn["yaw"][:, 0] == pytest.approx([0.06, 0.16])
    assert turn["x"][:, 0] == pytest.approx([0.1, 0.1 + 0.1 * math.cos(0.06)])
    assert turn["y"][:, 0] == pytest.approx([0.0, 0.1 * math.sin(0.06)])


@settings(max_examples=50, deadline=None)
@given(
    v0=st.floats(0.0, 1.0),
    w0=st.floats(-math.pi, math.pi),
    v_t=st.floats(-0.5, 1.5),
    w_t=st.floats(-4.0, 4.0),
    a_v=st.floats(0.5, 5.0),
    a_w=st.floats(math.pi / 6, 2 * math.pi),
    yaw=st.floats(-math.pi, math.pi),
)
def test_rollout_equals_accel_bounded_then_forward_euler(v0, w0, v_t, w_t, a_v, a_w, yaw):
    robot = robot_view(pose=(3.0, 4.0, yaw), velocity=(v0, w0), accel=(a_v, a_w))
    traj = rollout(robot, np.array([v_t]), np.array([w_t]), 12)
    x, y, th, v, w = 3.0, 4.0, yaw, v0, w0
    for k in range(12):
        v = accel_bounded(v_t, v, a_v, 0.1, 0.0, 1.0)
        w = accel_bounded(w_t, w, a_w, 0.1, -math.pi, math.pi)
        x, y, th = x + v * math.cos(th) * 0.1, y + v * math.sin(th) * 0.1, th + w * 0.1
        assert traj["v"][k, 0] == pytest.approx(v, abs=1e-12)
        assert traj["w"][k, 0] == pytest.approx(w, abs=1e-12)
        assert (traj["x"][k, 0], traj["y"][k, 0]) == pytest.approx((x, y), abs=1e-9)
        assert math.remainder(traj["yaw"][k, 0] - th, 2 * math.pi) == pytest.approx(0, abs=1e-9)


def test_rollout_equals_the_irsim_robot_of_navenv():
    from dclpp_dist.sim.env import NavEnv

    scenario = ScenarioConfig(n_obstacles=0, n_obstacles_consider_robot=0, max_steps=50)
    env = NavEnv(scenario, ObservationConfig(), run_seed=0)
    env.reset_task(5_000_001)
    layout = env.layout
    robot = robot_view(
        pose=env.world.robot_pose, accel=(layout.accel_v_mps2, layout.accel_omega_radps2)
    )
    targets = [(0.8, 1.5)] * 6 + [(0.3, -2.0)] * 6
    poses = []
    for v_t, w_t in targets:
        env.step_velocity(v_t, w_t)
        poses.append(env.world.robot_pose)
    # The rollout holds one target; chain two rollouts for the two targets.
    first = rollout(robot, [0.8], [1.5], 6)
    after = robot_view(
        pose=(first["x"][-1, 0], first["y"][-1, 0], first["yaw"][-1, 0]),
        velocity=(first["v"][-1, 0], first["w"][-1, 0]),
        accel=(layout.accel_v_mps2, layout.accel_omega_radps2),
    )
    second = rollout(after, [0.3], [-2.0], 6)
    xs = np.concatenate([first["x"][:, 0], second["x"][:, 0]])
    ys = np.concatenate([first["y"][:, 0], second["y"][:, 0]])
    assert np.allclose(xs, [p[0] for p in poses], atol=1e-9)
    assert np.allclose(ys, [p[1] for p in poses], atol=1e-9)
    assert env.world.robot_velocity == pytest.approx((second["v"][-1, 0], second["w"][-1, 0]))


# ------------------------------------------------------------------------------------ clearance


def test_clearance_to_a_disc_ahead_and_one_closing_in():
    robot = robot_view(pose=(0.0, 0.0, 0.0))
    still = np.zeros((3, 1))
    static = rollout_clearance(robot, discs((1.0, 0.0, 0.0, 0.0, 0.2)), still, still, still)
    assert static[:, 0] == pytest.approx([0.5, 0.5, 0.5])  # 1.0 - a - r
    closing = rollout_clearance(robot, discs((1.0, 0.0, -1.0, 0.0, 0.2)), still, still, still)
    assert closing[:, 0] == pytest.approx([0.4, 0.3, 0.2])  # the disc moves on k dt
    # Body frame: a robot turned 90 degrees has the disc beside it, at b instead of a.
    turned = np.full((1, 1), math.pi / 2)
    side = rollout_clearance(
        robot, discs((1.0, 0.0, 0.0, 0.0, 0.2)), np.zeros((1, 1)), np.zeros((1, 1)), turned
    )
    assert side[0, 0] == pytest.approx(1.0 - 0.25 - 0.2)
    assert np.all(np.isinf(rollout_clearance(robot, ObstacleView.empty(), still, still, still)))


def test_a_rollout_into_a_disc_is_a_hit_and_a_clear_one_is_not():
    robot = robot_view(pose=(5.0, 10.0, 0.0), velocity=(1.0, 0.0))
    ahead = discs((7.0, 10.0, 0.0, 0.0, 0.3))
    v, w = np.array([1.0, 1.0, 0.0]), np.array([0.0, 0.0, 0.0])
    out = score_candidates(robot, ahead, v[:1], w[:1], PARAMS)
    # Front face at 5.3 + t, disc edge at 6.7, margin 0.1: clearance < 0.1 once 1.4 - t < 0.1.
    assert out["hit_step"][0] == 14
    assert out["score"][0] < -50
    aside = discs((7.0, 12.0, 0.0, 0.0, 0.3))
    clear = score_candidates(robot, aside, v[:1], w[:1], PARAMS)
    assert clear["hit_step"][0] == K + 1
    assert clear["progress_m"][0] == pytest.approx(3.0)
    # Braking to a stop short of the disc ahead never comes within the margin.
    stop = score_candidates(robot, ahead, v[2:], w[2:], PARAMS)
    assert stop["hit_step"][0] == K + 1


def test_a_rollout_leaving_the_world_is_a_hit():
    robot = robot_view(pose=(19.05, 10.0, 0.0), velocity=(1.0, 0.0), goal=(19.5, 5.0))
    out = score_candidates(robot, ObstacleView.empty(), np.array([1.0]), np.array([0.0]), PARAMS)
    assert out["hit_step"][0] == 9  # x = 19.95 > 19.9 after 9 steps of 0.1 m


def test_steps_after_arriving_do_not_count():
    # The goal lies before the disc: the rollout arrives, then would hit; that is no hit.
    robot = robot_view(pose=(5.0, 10.0, 0.0), velocity=(1.0, 0.0), goal=(6.0, 10.0))
    out = score_candidates(
        robot, discs((7.2, 10.0, 0.0, 0.0, 0.3)), np.array([1.0]), np.array([0.0]), PARAMS
    )
    assert out["hit_step"][0] == K + 1
    assert out["progress_m"][0] == pytest.approx(0.9)  # arrived at 0.1 m from the goal


# -------------------------------------------------------------------------------------- planner


def test_no_obstacle_goal_ahead_goes_straight_at_full_speed():
    v, w = Avoider().plan(robot_view(velocity=(1.0, 0.0)), ObstacleView.empty())
    assert (v, w) == pytest.approx((1.0, 0.0))
    action = Avoider().act(robot_view(velocity=(1.0, 0.0)), ObstacleView.empty())
    assert action == pytest.approx([1.0, 0.0])


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_no_obstacle_turns_toward_a_goal_beside_it(side):
    _, w = Avoider().plan(robot_view(goal=(5.0, 10.0 + 5.0 * side)), ObstacleView.empty())
    assert np.sign(w) == side


def test_head_on_obstacle_makes_it_brake_or_turn_away():
    robot = robot_view(velocity=(1.0, 0.0))
    head_on = discs((9.0, 10.0, -0.5, 0.0, 0.4))
    straight = score_candidates(robot, head_on, np.array([1.0]), np.array([0.0]), PARAMS)
    assert straight["hit_step"][0] <= K  # going on would hit: the test means something
    v, w = Avoider().plan(robot, head_on)
    assert v < 0.99 or abs(w) > 0.3
    chosen = score_candidates(robot, head_on, np.array([v]), np.array([w]), PARAMS)
    assert chosen["hit_step"][0] == K + 1


def test_closed_loop_passes_a_disc_on_the_straight_line_to_the_goal():
    robot = robot_view(pose=(4.0, 10.0, 0.0), goal=(16.0, 10.0), accel=(2.0, 3.0))
    obstacle = discs((10.0, 10.0, 0.0, 0.0, 0.8))
    avoider = Avoider()
    for _ in range(400):
        v_t, w_t = avoider.plan(robot, obstacle)
        step = rollout(robot, [v_t], [w_t], 1)
        robot = robot_view(
            pose=(step["x"][0, 0], step["y"][0, 0], step["yaw"][0, 0]),
            velocity=(step["v"][0, 0], step["w"][0, 0]),
            goal=(16.0, 10.0),
            accel=(2.0, 3.0),
        )
        pose = [np.full((1, 1), q) for q in robot.pose]
        c = rollout_clearance(robot, obstacle, *pose)[0, 0]  # a static disc: k is irrelevant
        assert c > 0.0, f"touched the disc at {robot.pose}"
        if math.hypot(16.0 - robot.pose[0], 10.0 - robot.pose[1]) < 0.2:
            break
    else:
        pytest.fail(f"never reached the goal; ended at {robot.pose}")


def test_candidates_hold_the_grid_and_one_goal_turn_per_speed():
    v, w = candidates(robot_view(goal=(5.0, 15.0)), PARAMS)
    n = PARAMS.n_speeds * PARAMS.n_turn_rates
    assert v.shape == w.shape == (n + PARAMS.n_speeds,)
    assert np.all(w[n:] == pytest.approx(math.pi))  # clip(2.5 * pi/2, ±pi)
    assert v.min() == 0.0 and v.max() == 1.0
    assert w[:n].min() == pytest.approx(-math.pi) and w[:n].max() == pytest.approx(math.pi)


def test_a_moving_disc_grows_with_its_speed_and_the_time_ahead_up_to_the_cap():
    robot = robot_view(pose=(0.0, 0.0, 0.0))
    still = np.zeros((4, 1))
    # A disc passing sideways at 2 m/s: its centre stays 1 m ahead of the robot's x axis.
    passing = discs((1.0, 0.0, 0.0, 2.0, 0.2))
    plain = rollout_clearance(robot, passing, still, still, still)
    grown = rollout_clearance(robot, passing, still, still, still, 0.5, 0.15)
    t = 0.1 * np.arange(1, 5)
    assert grown[:, 0] == pytest.approx(plain[:, 0] - np.minimum(0.5 * 2.0 * t, 0.15))
    # A disc that stands still does not grow; gain 0 is the plain planner.
    parked = discs((1.0, 0.0, 0.0, 0.0, 0.2))
    assert rollout_clearance(robot, parked, still, still, still, 0.5, 0.15) == pytest.approx(
        rollout_clearance(robot, parked, still, still, still)
    )
    assert rollout_clearance(robot, passing, still, still, still, 0.0, 0.15) == pytest.approx(plain)
