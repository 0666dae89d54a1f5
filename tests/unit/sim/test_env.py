import hashlib
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import shapely
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from dclpp_dist.config import VARIANT_CHANNELS, VARIANTS, ObservationConfig, ScenarioConfig
from dclpp_dist.sim.env import (
    CALIBRATION_FIRST_SEED,
    CIRCLE_SEGMENTS,
    TRAINING_SEED_LOW,
    NavEnv,
    ObstacleLayout,
    TaskLayout,
    TaskSpec,
    accel_bounded,
    add_range_noise,
    is_validation_seed,
    robot_polygon,
    sample_task,
    seeded_tasks,
    task_for_seed,
    training_task_seed,
    validation_tasks,
    velocity_targets,
)

PAPER = ScenarioConfig()
EMPTY = ScenarioConfig(n_obstacles=0, n_obstacles_consider_robot=0)
ONE = ScenarioConfig(n_obstacles=1, n_obstacles_consider_robot=1)
TWO = ScenarioConfig(n_obstacles=2, n_obstacles_consider_robot=1)
ROBOT_RADIUS = math.hypot(0.30, 0.25)


def make_env(scenario=PAPER, variant="b0", **kw) -> NavEnv:
    return NavEnv(scenario, ObservationConfig(variant=variant), **kw)


def disc(x, y, r=0.4, speed=0.0, goal=None) -> ObstacleLayout:
    t = np.arange(CIRCLE_SEGMENTS) * (2 * math.pi / CIRCLE_SEGMENTS)
    return ObstacleLayout(
        vertices=np.column_stack((r * np.cos(t), r * np.sin(t))),
        position=np.array([x, y], float),
        goal=np.array(goal if goal is not None else (x, y), float),
        speed_mps=speed,
        is_circle=True,
        radius_m=r,
    )


def layout(start, goal, obstacles=(), seed=1, accel=(5.0, 2 * math.pi)) -> TaskLayout:
    return TaskLayout(
        seed=seed,
        speed_limit_mps=1.0,
        accel_v_mps2=accel[0],
        accel_omega_radps2=accel[1],
        start=np.array(start, float),
        goal=np.array(goal, float),
        obstacles=tuple(obstacles),
    )


def step(env, td, action):
    td.set("action", torch.tensor(action, dtype=torch.float32))
    return env.step(td)["next"]


def run_until_done(env, td, action, limit=500):
    rewards, states = [], [td["state"].numpy().copy()]
    for _ in range(limit):
        nxt = step(env, td, action)
        rewards.append(float(nxt["reward"]))
        states.append(nxt["state"].numpy().copy())
        if bool(nxt["done"]):
            return nxt, rewards, states
        td = nxt
    raise AssertionError("episode did not end")


# ------------------------------------------------------------------------------ tasks and seeds


def test_validation_tasks_are_the_100_paper_seeds_split_33_33_34():
    tasks = validation_tasks()
    assert [t.seed for t in tasks] == list(range(4_000_001, 4_000_101))
    limits = [t.speed_limit_mps for t in tasks]
    assert limits == [1.0] * 33 + [2.0] * 33 + [3.0] * 34
    assert all(is_validation_seed(t.seed) for t in tasks)
    assert not is_validation_seed(4_000_000) and not is_validation_seed(4_000_101)


def test_a_bare_validation_seed_keeps_its_split_speed_limit():
    assert task_for_seed(4_000_040) == TaskSpec(4_000_040, 2.0)
    assert task_for_seed(17) == TaskSpec(17, None)
    env = make_env()
    env.reset(TensorDict({"task_seed": torch.tensor(4_000_100)}, []))
    assert env.layout.speed_limit_mps == 3.0
    assert env.episode_summary()["task_seed"] == 4_000_100


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**31), st.integers(0, 1024), st.integers(0, 2**40))
def test_training_seeds_are_pure_int64_and_never_validation_seeds(run_seed, actor, episode):
    s = training_task_seed(run_seed, actor, episode)
    assert s == training_task_seed(run_seed, actor, episode)
    assert TRAINING_SEED_LOW <= s < 2**62 and not is_validation_seed(s)


def test_training_streams_differ_between_actors_and_episodes():
    seeds = {training_task_seed(1, a, e) for a in range(4) for e in range(50)}
    assert len(seeds) == 200


def test_a_reset_without_seed_takes_the_next_task_of_the_actor_stream():
    env = make_env(EMPTY, run_seed=3, actor_id=2)
    env.reset()
    first = env.episode_summary()["task_seed"]
    env.reset()
    assert (first, env.episode_summary()["task_seed"]) == (
        training_task_seed(3, 2, 0),
        training_task_seed(3, 2, 1),
    )
    assert env.layout.speed_limit_mps in (1.0, 2.0, 3.0)


def test_calibration_tasks_take_the_limits_in_turn_and_miss_the_other_splits():
    tasks = seeded_tasks(CALIBRATION_FIRST_SEED, 6)
    assert [t.seed for t in tasks] == list(
        range(CALIBRATION_FIRST_SEED, CALIBRATION_FIRST_SEED + 6)
    )
    assert [t.speed_limit_mps for t in tasks] == [
        (1.0, 2.0, 3.0)[s % 3] for s in range(CALIBRATION_FIRST_SEED, CALIBRATION_FIRST_SEED + 6)
    ]
    assert sorted({t.speed_limit_mps for t in tasks}) == [1.0, 2.0, 3.0]
    assert not any(is_validation_seed(t.seed) for t in seeded_tasks(CALIBRATION_FIRST_SEED, 1000))
    assert seeded_tasks(10, 2, (1.5,)) == [TaskSpec(10, 1.5), TaskSpec(11, 1.5)]
    assert seeded_tasks(4_000_101, 1)[0].seed == 4_000_101  # just past the validation split
    assert seeded_tasks(3_999_001, 1000)[-1].seed == 4_000_000  # just before it


@pytest.mark.parametrize(
    ("first", "n"),
    [
        (4_000_001, 1),  # the first validation seed
        (4_000_100, 5),  # the last one
        (3_999_990, 20),  # straddles the start of the split
        (2**32 - 1, 2),  # runs into the training seeds
        (2**32, 1),
        (-1, 3),
        (CALIBRATION_FIRST_SEED, 0),
    ],
)
def test_calibration_tasks_refuse_validation_and_training_seeds(first, n):
    with pytest.raises(ValueError):
        seeded_tasks(first, n)


def test_obstacle_states_are_the_true_centres_velocities_and_radii():
    env = make_env(TWO)
    td = env.reset_task(TaskSpec(CALIBRATION_FIRST_SEED, 2.0))
    centres, velocities, radii = env.world.obstacle_states()
    assert centres.shape == velocities.shape == (2, 2) and radii.shape == (2,)
    expected = np.array([o.position for o in env.layout.obstacles])
    assert np.allclose(centres, expected)
    assert np.allclose(radii, [o.radius_m for o in env.layout.obstacles])
    assert np.all(velocities == 0.0)  # every obstacle starts at rest
    for _ in range(5):
        td = step(env, td, [0.0, 0.0])
    before, _, _ = env.world.obstacle_states()
    td = step(env, td, [0.0, 0.0])
    after, velocities, _ = env.world.obstacle_states()
    assert np.any(velocities != 0.0)
    # The velocity is the one the last step moved the obstacle by: what the avoider extrapolates.
    assert np.allclose(after, before + 0.1 * velocities, atol=1e-9)
    # A copy: the caller cannot move the world's margins.
    radii[:] = 0.0
    assert np.all(env.world.obstacle_states()[2] > 0.0)
    empty = make_env(EMPTY)
    empty.reset_task(CALIBRATION_FIRST_SEED)
    assert [a.shape for a in empty.world.obstacle_states()] == [(0, 2), (0, 2), (0,)]


# --------------------------------------------------------------------------------------- layout


def test_layout_is_a_pure_function_of_the_seed_and_l_only_scales_speeds():
    a, b = sample_task(PAPER, TaskSpec(99)), sample_task(PAPER, TaskSpec(99))
    c = sample_task(PAPER, TaskSpec(99, 0.5))
    for x, y in ((a, b), (a, c)):
        assert np.array_equal(x.start, y.start) and np.array_equal(x.goal, y.goal)
        assert x.accel_v_mps2 == y.accel_v_mps2
        for o, p in zip(x.obstacles, y.obstacles, strict=True):
            assert np.array_equal(o.vertices, p.vertices)
            assert np.array_equal(o.position, p.position)
    assert [o.speed_mps for o in a.obstacles] == [o.speed_mps for o in b.obstacles]
    ratio = c.speed_limit_mps / a.speed_limit_mps
    assert [o.speed_mps * ratio for o in a.obstacles] == pytest.approx(
        [o.speed_mps for o in c.obstacles]
    )
    assert sample_task(PAPER, TaskSpec(100)).start.tolist() != a.start.tolist()


def test_start_goal_and_obstacles_meet_the_constraints_over_many_seeds():
    kinds, limits = set(), set()
    for seed in range(1, 151):
        t = sample_task(PAPER, TaskSpec(seed))
        limits.add(t.speed_limit_mps)
        assert 0.5 <= t.accel_v_mps2 <= 5.0 and math.pi / 6 <= t.accel_omega_radps2 <= 2 * math.pi
        assert np.all(t.start[:2] >= 1.0) and np.all(t.start[:2] <= 19.0)
        assert np.all(t.goal >= 1.0) and np.all(t.goal <= 19.0)
        assert np.hypot(*(t.goal - t.start[:2])) >= 2.0
        shapes = [shapely.Polygon(o.vertices + o.position) for o in t.obstacles]
        assert len(shapes) == 20
        robot = robot_polygon(t.start, 0.30, 0.25)
        assert min(robot.distance(s) for s in shapes) >= 0.5
        assert min(shapely.Point(t.goal).distance(s) for s in shapes) >= 0.5 + ROBOT_RADIUS
        for o, s in zip(t.obstacles, shapes, strict=True):
            kinds.add(o.is_circle)
            x0, y0, x1, y1 = s.bounds
            assert x0 >= 0 and y0 >= 0 and x1 <= 20 and y1 <= 20
            assert s.is_valid and s.convex_hull.area == pytest.approx(s.area)
            assert 0 <= o.speed_mps <= t.speed_limit_mps
    assert kinds == {True, False} and limits == {1.0, 2.0, 3.0}


def test_max_start_goal_distance_is_honoured():
    scenario = ScenarioConfig(
        n_obstacles=0, n_obstacles_consider_robot=0, max_start_goal_distance_m=4.0
    )
    d = [
        np.hypot(*(t.goal - t.start[:2]))
        for t in (sample_task(scenario, TaskSpec(s)) for s in range(300))
    ]
    assert min(d) >= 2.0 and max(d) <= 4.0 and max(d) > 3.8


def test_the_world_starts_with_the_sampled_clearance():
    env = make_env()
    for seed in (4_000_001, 4_000_050, 4_000_100):
        env.reset_task(seed)
        robot = env.world.robot.geometry
        assert min(robot.distance(o.geometry) for o in env.world.obstacles) >= 0.5 - 1e-9
        assert not env.world.collided


# -------------------------------------------------------------------------------------- obstacles


def test_twelve_obstacles_consider_the_robot_and_eight_ignore_it():
    roles = [o.obj_behavior.behavior_dict["target_roles"] for o in make_env().world.obstacles]
    assert roles.count("all") == 12 and roles.count("obstacle") == 8
    small = ScenarioConfig(n_obstacles=5, n_obstacles_consider_robot=2)
    roles = [o.obj_behavior.behavior_dict["target_roles"] for o in make_env(small).world.obstacles]
    assert roles == ["all", "all", "obstacle", "obstacle", "obstacle"]


def _pass_robot(env, considering: bool) -> tuple[float, float, float]:
    """(closest centre distance to the parked robot, max |x - 10|, final y) of an obstacle
    heading straight from (10, 6) through the robot at (10, 10) to (10, 14)."""
    mover = disc(10.0, 6.0, speed=1.0, goal=(10.0, 14.0))
    parked = disc(2.0, 2.0)
    obstacles = (mover, parked) if considering else (parked, mover)
    env.reset_layout(layout((10.0, 10.0, 0.0), (18.0, 18.0), obstacles))
    obj = env.world.obstacles[0 if considering else 1]
    closest, deviation = math.inf, 0.0
    for _ in range(60):
        env.world.step(0.0, 0.0)
        x, y = float(obj.state[0, 0]), float(obj.state[1, 0])
        closest = min(closest, math.hypot(x - 10.0, y - 10.0))
        deviation = max(deviation, abs(x - 10.0))
    return closest, deviation, y


def test_only_the_obstacles_that_consider_the_robot_avoid_it():
    env = make_env(TWO)
    closest, deviation, _ = _pass_robot(env, considering=True)
    assert closest > 0.4 + ROBOT_RADIUS and deviation > 0.01  # RVO keeps it off the robot
    closest, deviation, final_y = _pass_robot(env, considering=False)
    assert closest < 0.05 and deviation < 1e-9 and final_y > 11.0  # straight through


def test_obstacles_stay_inside_the_world_and_under_their_speed():
    env = make_env()
    td = env.reset_task(TaskSpec(4_000_090, 3.0))
    rng = np.random.default_rng(0)
    moving = 0
    for _ in range(120):
        nxt = step(env, td, rng.uniform(-1, 1, 2))
        td = nxt
        if bool(nxt["done"]):
            break
        for obj, o in zip(env.world.obstacles, env.layout.obstacles, strict=True):
            s = o.speed_mps
            moving += np.hypot(*obj.velocity_xy[:2, 0]) > 0.9 * s
            x0, y0, x1, y1 = obj.geometry.bounds
            assert x0 >= -1e-9 and y0 >= -1e-9 and x1 <= 20 + 1e-9 and y1 <= 20 + 1e-9
            assert np.hypot(*obj.velocity_xy[:2, 0]) <= s + 1e-9
    assert moving > 100


def test_an_obstacle_driven_at_the_border_is_held_inside():
    env = make_env(ONE)
    env.reset_layout(
        layout((5, 5, 0), (5, 8), [disc(18.0, 10.0, r=0.5, speed=3.0, goal=(30.0, 10.0))])
    )
    obj = env.world.obstacles[0]
    for _ in range(20):
        env.world.step(0.0, 0.0)
        assert obj.geometry.bounds[2] <= 20.0 + 1e-9
    assert float(obj.state[0, 0]) == pytest.approx(19.5)


# ---------------------------------------------------------------------------- actions and state


def test_action_mapping():
    assert velocity_targets((-1, -1), 1.0, math.pi) == (0.0, -math.pi)
    assert velocity_targets((1, 1), 1.0, math.pi) == (1.0, math.pi)
    assert velocity_targets((0, 0.5), 1.0, math.pi) == (0.5, math.pi / 2)
    assert velocity_targets((3, -7), 1.0, math.pi) == (1.0, -math.pi)
    with pytest.raises(ValueError, match="finite"):
        velocity_targets((float("nan"), 0.0), 1.0, math.pi)


@given(st.floats(-5, 5), st.floats(0, 1), st.floats(0.1, 10))
def test_accel_bounded_moves_at_most_one_window(target, current, accel):
    v = accel_bounded(target, current, accel, 0.1, 0.0, 1.0)
    assert 0.0 <= v <= 1.0
    assert abs(v - current) <= accel * 0.1 + 1e-12
    if abs(target - current) <= accel * 0.1 and 0 <= target <= 1:
        assert v == target


def test_speed_changes_are_bounded_by_the_episode_acceleration_limits():
    env = make_env(EMPTY)
    a_v, a_w = 0.5, math.pi / 6
    td = env.reset_layout(layout((10, 10, 0), (19, 19), accel=(a_v, a_w)))
    for k in range(1, 25):
        td = step(env, td, (1.0, 1.0))
        v, w = td["state"][2].item(), td["state"][3].item()
        assert v == pytest.approx(min(k * a_v * 0.1, 1.0), abs=1e-6)
        assert w == pytest.approx(min(k * a_w * 0.1, math.pi), abs=1e-6)
    v_peak = td["state"][2].item()
    td = step(env, td, (-1.0, 0.0))
    assert td["state"][2].item() == pytest.approx(v_peak - a_v * 0.1, abs=1e-6)
    assert td["state"][6:8].tolist() == pytest.approx([a_v, a_w])


def test_state_vector_has_goal_bearing_in_the_body_frame():
    env = make_env(EMPTY)
    for goal, bearing in (((5, 8), 0.0), ((8, 5), -math.pi / 2), ((2, 5), math.pi / 2)):
        s = env.reset_layout(layout((5, 5, math.pi / 2), goal))["state"].numpy()
        assert s[0] == pytest.approx(3.0) and s[1] == pytest.approx(bearing, abs=1e-6)
        assert s[2:6].tolist() == pytest.approx([0, 0, 1.0, math.pi])
    s = env.reset_layout(layout((5, 5, 3.0), (5 + math.cos(-3.0), 5 + math.sin(-3.0))))["state"]
    assert s[1].item() == pytest.approx(-6.0 + 2 * math.pi, abs=1e-5)  # wrapped into [-π, π)


# ------------------------------------------------------------------------- reward and episodes


def test_arrival_terminates_with_plus_ten_after_progress_rewards():
    env = make_env(EMPTY)
    td = env.reset_layout(layout((10, 10, 0), (11.5, 10)))
    nxt, rewards, states = run_until_done(env, td, (1.0, 0.0))
    assert bool(nxt["arrived"]) and bool(nxt["terminated"]) and not bool(nxt["truncated"])
    assert rewards[-1] == 10.0 and states[-1][0] < 0.2
    d = [s[0] for s in states]
    assert rewards[:-1] == pytest.approx(
        [2 * (d[i] - d[i + 1]) for i in range(len(d) - 2)], abs=1e-5
    )
    summary = env.episode_summary()
    assert summary["arrived"] and not summary["collided"] and summary["steps"] == len(rewards)
    assert summary["time_s"] == pytest.approx(0.1 * len(rewards))
    assert summary["path_length_m"] == pytest.approx(1.5 - states[-1][0], abs=1e-5)


def test_collision_terminates_with_minus_ten():
    env = make_env(ONE)
    td = env.reset_layout(layout((10, 10, 0), (10, 16), [disc(12.0, 10.0, r=0.4)]))
    nxt, rewards, _ = run_until_done(env, td, (1.0, 0.0))
    assert bool(nxt["collided"]) and bool(nxt["terminated"]) and not bool(nxt["arrived"])
    assert rewards[-1] == -10.0 and env.episode_summary()["collided"]


def test_leaving_the_world_terminates_with_minus_ten():
    env = make_env(EMPTY)
    td = env.reset_layout(layout((0.5, 10, math.pi), (5, 10)))
    nxt, rewards, _ = run_until_done(env, td, (1.0, 0.0))
    assert bool(nxt["left_world"]) and bool(nxt["terminated"]) and not bool(nxt["collided"])
    assert rewards[-1] == -10.0 and env.episode_summary()["left_world"]
    assert env.world.robot_pose[0] < 0


def test_the_step_limit_truncates():
    env = make_env(ScenarioConfig(n_obstacles=0, n_obstacles_consider_robot=0, max_steps=5))
    td = env.reset_layout(layout((10, 10, 0), (15, 10)))
    nxt, rewards, _ = run_until_done(env, td, (-1.0, 0.0))
    assert bool(nxt["truncated"]) and bool(nxt["done"]) and not bool(nxt["terminated"])
    assert rewards == [0.0] * 5 and env.episode_summary()["truncated"]


# --------------------------------------------------------------------------------- lidar / noise


def test_range_noise_has_the_paper_statistics():
    rng = np.random.default_rng(0)
    clean = rng.uniform(0.5, 14.0, 400_000)
    valid = np.ones_like(clean, bool)
    noisy, ok = add_range_noise(
        clean, valid, rng, uniform_m=0.01, relative_std=0.01, range_min_m=0.02, range_max_m=15.0
    )
    assert ok.all()
    e = noisy - clean
    assert abs(e.mean()) < 4 * e.std() / math.sqrt(e.size)
    for lo in (0.5, 4.0, 8.0, 12.0):
        m = (clean >= lo) & (clean < lo + 2)
        expected = np.sqrt(((0.01 * clean[m]) ** 2 + 0.01**2 / 3).mean())
        assert e[m].std() == pytest.approx(expected, rel=0.03)
        assert abs(e[m]).max() <= 0.01 + 6 * 0.01 * clean[m].max()


def test_noise_pushing_a_return_out_of_band_loses_it():
    clean = np.array([14.999, 0.0201, 7.0, 15.0])
    valid = np.array([True, True, True, False])
    rng = np.random.default_rng(1)
    for _ in range(50):
        noisy, ok = add_range_noise(
            clean, valid, rng, uniform_m=0.01, relative_std=0.01, range_min_m=0.02, range_max_m=15.0
        )
        assert np.all((noisy >= 0.02) & (noisy <= 15.0))
        assert not ok[3] and noisy[3] == 15.0
        assert ok[0] == (noisy[0] < 15.0) and ok[1] == (noisy[1] > 0.02)


def test_env_scans_carry_one_percent_noise_against_the_clean_range():
    env = make_env()
    assert env.world.lidar.noise is False  # IR-SIM's own noise is off
    td = env.reset_task(4_000_010)
    rel = []
    rng = np.random.default_rng(2)
    for _ in range(60):
        nxt = step(env, td, rng.uniform(-1, 1, 2))
        clean, valid = env.world.lidar.range_data, env.world.lidar.valid
        both = valid & env.last_valid & (clean > 5.0)
        rel.append((env.last_ranges[both] - clean[both]) / clean[both])
        assert np.array_equal(env.last_ranges[~valid], clean[~valid])
        td = env.reset_task(4_000_011) if bool(nxt["done"]) else nxt
    rel = np.concatenate(rel)
    assert rel.size > 2000
    assert abs(rel.mean()) < 0.001 and 0.0095 < rel.std() < 0.0115


def test_vectorised_hit_resolution_matches_irsims_own():
    env = make_env()
    td = env.reset_task(4_000_070)
    rng = np.random.default_rng(3)
    world = env.world
    for _ in range(15):
        td = step(env, td, rng.uniform(-1, 1, 2))
    pose = world.robot.state[0:3]
    out = {}
    for fast in (False, True):
        world.use_fast_hits(fast)
        world.lidar.step(pose)
        out[fast] = (
            world.lidar.range_data.copy(),
            world.lidar.valid.copy(),
            world.lidar.radial_velocity.copy(),
        )
    assert out[True][1].sum() > 50
    assert np.array_equal(out[True][0], out[False][0])
    assert np.array_equal(out[True][1], out[False][1])
    np.testing.assert_allclose(out[True][2], out[False][2], atol=1e-12)


def test_g2_oracle_velocity_is_the_hit_obstacles_relative_to_the_robot_in_body_axes():
    env = make_env(variant="g2")
    td = env.reset_task(TaskSpec(4_000_080, 3.0))
    world = env.world
    rng = np.random.default_rng(4)
    checked = moving = 0
    for _ in range(12):
        td = step(env, td, (rng.uniform(0, 1), rng.uniform(-1, 1)))
        if bool(td["done"]):
            break
        lidar = world.lidar
        x, y, yaw = world.robot_pose
        rel = env.relative_velocity_body(world.robot_pose, lidar.valid)
        hits = lidar._beam_origin + lidar.range_data[:, None] * lidar._beam_directions
        v_robot = world.robot.velocity_xy[:2, 0]
        rot_t = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        for b in np.flatnonzero(lidar.valid)[::7]:
            p = shapely.Point(hits[b])
            dist = np.array([o.geometry.boundary.distance(p) for o in world.obstacles])
            order = np.argsort(dist)
            if dist[order[0]] > 1e-7 or dist[order[1]] < 1e-4:
                continue  # not a clean single-object hit (the world has no other surfaces)
            v_obj = world.obstacles[order[0]].velocity_xy[:2, 0]
            np.testing.assert_allclose(rel[b], rot_t @ (v_obj - v_robot), atol=1e-12)
            radial = np.dot(v_obj - v_robot, lidar._beam_directions[b])
            assert lidar.radial_velocity[b] == pytest.approx(radial, abs=1e-12)
            checked += 1
            moving += np.hypot(*v_obj) > 0.1
        assert np.all(rel[~lidar.valid] == 0)
    assert checked > 100 and moving > 20


# ------------------------------------------------------------------------ determinism and specs


def _trajectory_digest(env, seed, n_steps=80) -> str:
    """Hash of observations, rewards and every obstacle state; the robot mostly turns in place
    (few collisions) while the obstacles reach goals and draw new ones from IR-SIM's RNG."""
    h = hashlib.sha256()
    td = env.reset_task(seed)
    h.update(td["points"].numpy().tobytes())
    h.update(td["state"].numpy().tobytes())
    rng = np.random.default_rng(5)
    for _ in range(n_steps):
        td = step(env, td, (rng.uniform(-1, -0.6), rng.uniform(-1, 1)))
        for key in ("points", "state", "reward", "done"):
            h.update(td[key].numpy().tobytes())
        for obj in env.world.obstacles:
            h.update(obj.state.tobytes())
        if bool(td["done"]):
            break
    return h.hexdigest()


def test_same_task_seed_gives_bit_identical_episodes_in_a_reused_world():
    env = make_env(variant="g2")
    first_obs = env.reset_task(4_000_099)["points"].clone()
    a = _trajectory_digest(env, 4_000_099)
    env.reset_task(123)
    _trajectory_digest(env, 77)  # something else in between
    other = make_env(variant="g2")  # a second env on the shared world
    assert other.world is env.world
    assert torch.equal(other.reset_task(4_000_099)["points"], first_obs)
    assert _trajectory_digest(other, 4_000_099) == a == _trajectory_digest(env, 4_000_099)
    assert _trajectory_digest(env, 4_000_098) != a


@pytest.mark.slow
def test_same_task_seed_gives_bit_identical_episodes_in_a_fresh_process():
    script = textwrap.dedent("""
        import sys
        sys.path.insert(0, {tests!r})
        from test_env import _trajectory_digest, make_env
        print(_trajectory_digest(make_env(variant="g2"), 4_000_099))
    """).format(tests=os.path.dirname(__file__))
    env_vars = dict(os.environ, OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    fresh = (
        subprocess.run(
            [sys.executable, "-c", script],
            capture_output=True,
            text=True,
            env=env_vars,
            timeout=120,
            check=True,
        )
        .stdout.strip()
        .splitlines()[-1]
    )
    here = make_env(variant="g2")
    here.reset_task(5)
    assert fresh == _trajectory_digest(here, 4_000_099)


@pytest.mark.parametrize("variant", VARIANTS)
def test_check_env_specs_passes_for_every_variant(variant):
    env = make_env(variant=variant)
    check_env_specs(env, seed=None)
    td = env.reset()
    assert td["points"].shape == (90, VARIANT_CHANNELS[variant])
    assert td["points"].dtype == torch.float32 and td["state"].shape == (8,)


def test_an_env_whose_world_was_reset_by_another_refuses_to_step():
    a, b = make_env(EMPTY), make_env(EMPTY)
    td = a.reset_task(1)
    b.reset_task(2)
    with pytest.raises(RuntimeError, match="another NavEnv"):
        step(a, td, (0.0, 0.0))


def test_episode_summary_has_the_evaluator_fields():
    env = make_env(EMPTY)
    env.reset_task(TaskSpec(8, 2.0))
    s = env.episode_summary()
    assert set(s) == {
        "task_seed",
        "speed_limit_mps",
        "steps",
        "time_s",
        "path_length_m",
        "arrived",
        "collided",
        "left_world",
        "truncated",
    }
    assert s["task_seed"] == 8 and s["speed_limit_mps"] == 2.0 and s["steps"] == 0


def test_the_irsim_env_is_reachable_for_rendering():
    env = make_env(EMPTY)
    assert env.sim is env.world.sim and env.sim.robot is env.world.robot


def test_bench_sim_prints_the_speed_fields(monkeypatch, capsys):
    import argparse
    import json

    from dclpp_dist.benchmarks import sim

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(var, "1")
    parser = argparse.ArgumentParser()
    sim.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "sim",
            "--steps",
            "20",
            "--blocks",
            "2",
            "--variant",
            "g2",
            "--set",
            "scenario.n_obstacles=0",
            "--set",
            "scenario.n_obstacles_consider_robot=0",
        ]
    )
    threads = torch.get_num_threads()
    try:
        assert args.handler(args) == 0
    finally:
        torch.set_num_threads(threads)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["variant"] == "g2" and out["steps"] == 20 and out["same_work"]
    for key in ("env_steps_per_s", "bare_irsim_steps_per_s", "ratio"):
        assert out[key] > 0
