"""The §IV-A scenario on IR-SIM 2.12 and its TorchRL wrapper `NavEnv`; the only irsim importer.

Three layers, top to bottom:

* tasks -- `TaskSpec`, `validation_tasks()`, `training_task_seed()`: which episode to play;
* `sample_task(scenario, task)` -- pure numpy: a task seed -> a `TaskLayout` (obstacle shapes,
  positions, goals and speeds; robot start, goal and acceleration limits). The seed decides
  everything: the layout, IR-SIM's own RNG (obstacle wander goals) and the range noise;
* `SimWorld` -- one IR-SIM world, built once per process and mutated in place per episode, and
  `NavEnv`, the TorchRL `EnvBase` over it (observation of `dclpp_dist.sim.observation`, reward of
  `dclpp_dist.sim.reward`).

Scenario choices the paper leaves open (all documented in the names below):
obstacles are circles (radius U[0.2, 0.6] m, drawn as regular 24-gons: IR-SIM's circles are
64-gons, and ray casting cost grows with boundary segments; the chord error is <= 0.86 % of the
radius, under the range noise) or convex polygons (3-6 vertices on a circle of radius
U[0.3, 0.7] m, random orientation), half and half in expectation; they start >= 0.3 m apart and
wander between random goals in the interior. Each obstacle's preferred speed is U[0, L] as a
speed norm: IR-SIM's omni RVO bounds each axis, so its command is rescaled to that norm. Obstacle
centres are clamped so that their geometry stays inside the world. The robot starts and the goal
lies >= 1 m inside the world; the start footprint has >= `min_start_clearance_m` to every
obstacle, and so has the circumscribed disc of the robot placed on the goal. "Leaving the world"
means the robot centre leaves [0, W]^2.

IR-SIM reaches its RNG and parameters through process-global proxies (rebound to whichever env
was called last), and building a world costs far more than the ~15 ms in-place reset: one world
per process. `shared_world` hands every NavEnv of a process with the same world structure the same
`SimWorld`; such envs must be used one at a time (a step after another env's reset raises).
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import torch
import yaml
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from dclpp_dist.config import STATE_DIM, VARIANT_CHANNELS, ObservationConfig, ScenarioConfig
from dclpp_dist.sim import geometry, observation
from dclpp_dist.sim.reward import step_events, step_reward

# ---------------------------------------------------------------------------------------- tasks

VALIDATION_FIRST_SEED = 4_000_001
"""First of the 100 validation task seeds (§IV-A)."""
VALIDATION_TASK_COUNT = 100
"""Number of validation tasks: seeds 4,000,001-4,000,100."""
PAPER_SPEED_LIMITS_MPS = (1.0, 2.0, 3.0)
"""Obstacle preferred-speed limits L of the validation split, 33/33/34 tasks [m/s]."""
TRAINING_SEED_LOW = 2**32
"""Training task seeds lie in [2^32, 2^62): never a validation seed, always an int64."""
CALIBRATION_FIRST_SEED = 5_000_001
"""First seed of the calibration tasks (`seeded_tasks`): scenarios are chosen on them, by
non-learned controllers only, and no run is ever scored on them."""
_TRAINING_SEED_SPAN = 2**62 - 2**32
_TRAINING_STREAM_TAG = 0x7A5C
_LAYOUT_STREAM, _NOISE_STREAM = 0, 1


@dataclass(frozen=True)
class TaskSpec:
    """One episode: its seed and, optionally, the obstacle speed limit L (None: from the seed)."""

    seed: int
    speed_limit_mps: float | None = None


def validation_tasks(
    speed_limits_mps: tuple[float, ...] = PAPER_SPEED_LIMITS_MPS,
) -> list[TaskSpec]:
    """The 100 validation tasks: seeds 4,000,001-4,000,100 in consecutive near-equal L groups
    (33, 33, 34 for three limits; the last group takes the remainder)."""
    k = len(speed_limits_mps)
    per_group = VALIDATION_TASK_COUNT // k
    tasks = []
    for i in range(VALIDATION_TASK_COUNT):
        group = min(i // per_group, k - 1)
        tasks.append(TaskSpec(VALIDATION_FIRST_SEED + i, float(speed_limits_mps[group])))
    return tasks


def is_validation_seed(seed: int) -> bool:
    return VALIDATION_FIRST_SEED <= seed < VALIDATION_FIRST_SEED + VALIDATION_TASK_COUNT


def seeded_tasks(
    first_seed: int,
    n_tasks: int,
    speed_limits_mps: tuple[float, ...] = PAPER_SPEED_LIMITS_MPS,
) -> list[TaskSpec]:
    """`n_tasks` tasks of seeds first_seed, first_seed + 1, ...; seed s plays L =
    speed_limits_mps[s mod k] (k limits: a seed is always the same task, and consecutive seeds
    take the limits in turn). For calibrating scenarios on seeds no run is scored on.

    ValueError if a seed is negative, a validation seed or a training seed (>= 2^32).
    """
    first, n = int(first_seed), int(n_tasks)
    last = first + n - 1
    if n < 1:
        raise ValueError(f"need at least one task, got {n}")
    if first < 0 or last >= TRAINING_SEED_LOW:
        raise ValueError(f"task seeds {first}-{last} must lie in [0, 2^32) (training seeds above)")
    if first < VALIDATION_FIRST_SEED + VALIDATION_TASK_COUNT and last >= VALIDATION_FIRST_SEED:
        raise ValueError(
            f"task seeds {first}-{last} overlap the validation seeds {VALIDATION_FIRST_SEED}-"
            f"{VALIDATION_FIRST_SEED + VALIDATION_TASK_COUNT - 1}"
        )
    k = len(speed_limits_mps)
    return [TaskSpec(s, float(speed_limits_mps[s % k])) for s in range(first, last + 1)]


def task_for_seed(seed: int) -> TaskSpec:
    """The task a bare seed names: a validation seed keeps its split's L, any other draws L."""
    seed = int(seed)
    if is_validation_seed(seed):
        return validation_tasks()[seed - VALIDATION_FIRST_SEED]
    return TaskSpec(seed, None)


def training_task_seed(
    run_seed: int, actor_id: int, episode_index: int, task_stream: int = 0
) -> int:
    """Seed of an actor's `episode_index`-th training task; pure, in [2^32, 2^62).

    `task_stream` (0: serial mode's) tells apart processes of one actor id: a restarted actor
    draws a new one, so it never replays a task sequence already played.
    """
    if min(run_seed, actor_id, episode_index, task_stream) < 0:
        raise ValueError("run_seed, actor_id, episode_index and task_stream must be >= 0")
    words = [_TRAINING_STREAM_TAG, run_seed, actor_id, episode_index]
    ss = np.random.SeedSequence(words + [task_stream] if task_stream else words)
    word = int(ss.generate_state(1, np.uint64)[0])
    return TRAINING_SEED_LOW + word % _TRAINING_SEED_SPAN


def _stream(seed: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(stream,)))


# --------------------------------------------------------------------------------------- layout

CIRCLE_PROBABILITY = 0.5
"""Chance that an obstacle is a circle (else a convex polygon)."""
CIRCLE_RADIUS_RANGE_M = (0.2, 0.6)
"""Circle obstacle radius draw [m]."""
CIRCLE_SEGMENTS = 24
"""Boundary segments of a circle obstacle (a regular polygon inscribed in the circle)."""
POLYGON_RADIUS_RANGE_M = (0.3, 0.7)
"""Circumradius draw of a polygon obstacle's vertex circle [m]."""
POLYGON_VERTICES_RANGE = (3, 6)
"""Vertex count draw (inclusive) of a polygon obstacle."""
OBSTACLE_GAP_M = 0.3
"""Minimum initial gap between the circumscribed discs of two obstacles [m]."""
INTERIOR_MARGIN_M = 1.0
"""Start, goal and obstacle goals keep at least this distance to the world border [m]."""
OBSTACLE_GOAL_THRESHOLD_M = 0.3
"""An obstacle counts as arrived (and wanders to a new goal) within this distance [m]."""
_PLACEMENT_TRIES = 200
_START_GOAL_TRIES = 20_000


@dataclass(frozen=True, eq=False)
class ObstacleLayout:
    """One obstacle of a task, world frame [m]."""

    vertices: np.ndarray
    """(K, 2) convex boundary, CCW, about the obstacle's reference point (its centroid)."""
    position: np.ndarray
    """(2,) initial reference point."""
    goal: np.ndarray
    """(2,) first RVO goal."""
    speed_mps: float
    """Preferred speed (speed norm bound) [m/s]."""
    is_circle: bool
    radius_m: float
    """Circumscribed radius about the reference point."""


@dataclass(frozen=True, eq=False)
class TaskLayout:
    """Everything an episode starts from; a pure function of (scenario, task)."""

    seed: int
    speed_limit_mps: float
    accel_v_mps2: float
    accel_omega_radps2: float
    start: np.ndarray
    """(3,) robot x, y [m], yaw [rad]."""
    goal: np.ndarray
    """(2,) goal x, y [m]."""
    obstacles: tuple[ObstacleLayout, ...]


def _interior_margin(world_size_m: float) -> float:
    return min(INTERIOR_MARGIN_M, world_size_m / 4)


def _sample_shape(rng: np.random.Generator) -> tuple[np.ndarray, bool]:
    if rng.uniform() < CIRCLE_PROBABILITY:
        r = rng.uniform(*CIRCLE_RADIUS_RANGE_M)
        t = np.arange(CIRCLE_SEGMENTS) * (2 * math.pi / CIRCLE_SEGMENTS)
        return np.column_stack((r * np.cos(t), r * np.sin(t))), True
    k = int(rng.integers(POLYGON_VERTICES_RANGE[0], POLYGON_VERTICES_RANGE[1] + 1))
    r = rng.uniform(*POLYGON_RADIUS_RANGE_M)
    spacing = 2 * math.pi / k
    # Jitter below half the spacing keeps the angles increasing: points on a circle in angular
    # order always form a convex polygon.
    t = rng.uniform(-math.pi, math.pi) + spacing * (np.arange(k) + rng.uniform(-0.35, 0.35, k))
    v = np.column_stack((r * np.cos(t), r * np.sin(t)))
    c = shapely.Polygon(v).centroid
    return v - (c.x, c.y), False


def robot_polygon(pose, half_length_m: float, half_width_m: float) -> shapely.Polygon:
    """The robot rectangle at pose (x, y, yaw), world frame."""
    x, y, yaw = (float(p) for p in pose)
    corners = np.array(
        [
            [half_length_m, half_width_m],
            [-half_length_m, half_width_m],
            [-half_length_m, -half_width_m],
            [half_length_m, -half_width_m],
        ]
    )
    c, s = math.cos(yaw), math.sin(yaw)
    return shapely.Polygon(corners @ np.array([[c, s], [-s, c]]) + (x, y))


def sample_task(scenario: ScenarioConfig, task: TaskSpec) -> TaskLayout:
    """The layout of `task`: a pure function of the scenario and the task seed (and L override)."""
    rng = _stream(task.seed, _LAYOUT_STREAM)
    # Always draw L so that overriding it leaves every other draw unchanged.
    drawn_limit = float(rng.choice(np.asarray(scenario.speed_limits_mps, dtype=float)))
    limit = drawn_limit if task.speed_limit_mps is None else float(task.speed_limit_mps)
    accel_v = rng.uniform(scenario.accel_v_min_mps2, scenario.accel_v_max_mps2)
    accel_w = rng.uniform(scenario.accel_omega_min_radps2, scenario.accel_omega_max_radps2)
    size = scenario.world_size_m
    margin = _interior_margin(size)

    obstacles: list[ObstacleLayout] = []
    for _ in range(scenario.n_obstacles):
        vertices, is_circle = _sample_shape(rng)
        radius = float(np.max(np.hypot(vertices[:, 0], vertices[:, 1])))
        lo, hi = min(radius, size / 2), max(size - radius, size / 2)
        for _try in range(_PLACEMENT_TRIES):
            p = rng.uniform(lo, hi, 2)
            if all(
                np.hypot(*(p - o.position)) >= radius + o.radius_m + OBSTACLE_GAP_M
                for o in obstacles
            ):
                break
        goal = rng.uniform(margin, size - margin, 2)
        speed = rng.uniform(0.0, limit)
        obstacles.append(
            ObstacleLayout(
                vertices=vertices,
                position=p,
                goal=goal,
                speed_mps=float(speed),
                is_circle=is_circle,
                radius_m=radius,
            )
        )

    shapes = [shapely.Polygon(o.vertices + o.position) for o in obstacles]
    a, b = scenario.robot_half_length_m, scenario.robot_half_width_m
    clearance = scenario.min_start_clearance_m
    for _try in range(_START_GOAL_TRIES):
        start = np.array([*rng.uniform(margin, size - margin, 2), rng.uniform(-math.pi, math.pi)])
        if not shapes or shapely.distance(robot_polygon(start, a, b), shapes).min() >= clearance:
            break
    else:
        raise RuntimeError(f"task {task.seed}: no start with {clearance} m clearance found")

    goal_clearance = clearance + math.hypot(a, b)
    lo_d = scenario.min_start_goal_distance_m
    hi_d = scenario.max_start_goal_distance_m
    for _try in range(_START_GOAL_TRIES):
        if hi_d > 0:
            d, t = rng.uniform(lo_d, hi_d), rng.uniform(-math.pi, math.pi)
            goal = start[:2] + d * np.array([math.cos(t), math.sin(t)])
            if not (np.all(goal >= margin) and np.all(goal <= size - margin)):
                continue
        else:
            goal = rng.uniform(margin, size - margin, 2)
            if np.hypot(*(goal - start[:2])) < lo_d:
                continue
        if not shapes or shapely.distance(shapely.Point(goal), shapes).min() >= goal_clearance:
            break
    else:
        raise RuntimeError(f"task {task.seed}: no goal {lo_d}-{hi_d or 'inf'} m from the start")

    return TaskLayout(
        seed=int(task.seed),
        speed_limit_mps=limit,
        accel_v_mps2=float(accel_v),
        accel_omega_radps2=float(accel_w),
        start=start,
        goal=goal,
        obstacles=tuple(obstacles),
    )


# ------------------------------------------------------------------------------- robot control


def velocity_targets(action, v_max_mps: float, omega_max_radps: float) -> tuple[float, float]:
    """(a_v, a_ω) in [-1, 1]^2, clipped -> (v, ω) targets ((a_v + 1) v_max / 2, a_ω ω_max)."""
    a_v, a_w = float(action[0]), float(action[1])
    if not (math.isfinite(a_v) and math.isfinite(a_w)):
        raise ValueError(f"action must be finite, got ({a_v}, {a_w})")
    a_v = min(max(a_v, -1.0), 1.0)
    a_w = min(max(a_w, -1.0), 1.0)
    return (a_v + 1.0) * v_max_mps / 2.0, a_w * omega_max_radps


def accel_bounded(
    target: float, current: float, accel: float, dt: float, low: float, high: float
) -> float:
    """`target` moved at most accel * dt away from `current`, then clipped to [low, high]."""
    step = accel * dt
    return min(max(min(max(target, current - step), current + step), low), high)


def wrap_to_pi(angle: float) -> float:
    """Angle wrapped to [-π, π)."""
    return (angle + math.pi) % (2 * math.pi) - math.pi


def add_range_noise(
    ranges: np.ndarray,
    valid: np.ndarray,
    rng: np.random.Generator,
    *,
    uniform_m: float,
    relative_std: float,
    range_min_m: float,
    range_max_m: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Paper range noise U[-u, u] + N(0, (s r)^2) on valid beams (N,); a noisy return outside
    [range_min, range_max] is lost (read range_max, or range_min in the blind zone)."""
    n = ranges.shape[0]
    noise = rng.uniform(-uniform_m, uniform_m, n) + rng.standard_normal(n) * (relative_std * ranges)
    noisy = ranges + noise
    ok = valid & (noisy >= range_min_m) & (noisy <= range_max_m)
    out = np.where(ok, noisy, ranges)
    out[valid & (noisy > range_max_m)] = range_max_m
    out[valid & (noisy < range_min_m)] = range_min_m
    return out, ok


# ---------------------------------------------------------------------------------------- world


def _structure(s: ScenarioConfig) -> tuple:
    """The ScenarioConfig fields fixed when the IR-SIM world is built (the rest are per episode)."""
    return (
        s.world_size_m,
        s.step_time_s,
        s.n_obstacles,
        s.n_obstacles_consider_robot,
        s.robot_half_length_m,
        s.robot_half_width_m,
        s.v_max_mps,
        s.omega_max_radps,
        s.goal_threshold_m,
        s.lidar_beams,
        s.lidar_range_min_m,
        s.lidar_range_max_m,
    )


def world_config(s: ScenarioConfig) -> dict[str, Any]:
    """The IR-SIM YAML content of the scenario's world (obstacle shapes, states: placeholders)."""
    size = s.world_size_m
    margin = _interior_margin(size)
    lidar = {
        "name": "fmcw_lidar2d",
        "number": s.lidar_beams,
        "range_min": s.lidar_range_min_m,
        "range_max": s.lidar_range_max_m,
        # The increment is range / (number - 1): a full 2π would duplicate a beam.
        "angle_range": 2 * math.pi * (s.lidar_beams - 1) / s.lidar_beams,
        "noise": False,
        "motion_compensate": False,
        "velocity_noise_std": 0.0,
    }
    robot = {
        "kinematics": {"name": "diff"},
        "shape": {
            "name": "rectangle",
            "length": 2 * s.robot_half_length_m,
            "width": 2 * s.robot_half_width_m,
        },
        "state": [size / 2, size / 2, 0.0],
        "goal": [size / 2 + 1, size / 2, 0.0],
        "vel_min": [0.0, -s.omega_max_radps],
        "vel_max": [s.v_max_mps, s.omega_max_radps],
        "goal_threshold": s.goal_threshold_m,
        "sensors": [lidar],
    }
    obstacles = []
    for i in range(s.n_obstacles):
        roles = "all" if i < s.n_obstacles_consider_robot else "obstacle"
        obstacles.append(
            {
                "kinematics": {"name": "omni"},
                "shape": {"name": "polygon", "vertices": [[-0.2, -0.2], [0.2, -0.2], [0.2, 0.2]]},
                "state": [1.0 + i * 0.01, 1.0, 0.0],
                "goal": [size / 2, size / 2, 0.0],
                "vel_min": [-1.0, -1.0],
                "vel_max": [1.0, 1.0],
                "goal_threshold": OBSTACLE_GOAL_THRESHOLD_M,
                "behavior": {
                    "name": "rvo",
                    "target_roles": roles,
                    "vxmax": 1.0,
                    "vymax": 1.0,
                    "wander": True,
                    "range_low": [margin, margin, -math.pi],
                    "range_high": [size - margin, size - margin, math.pi],
                },
            }
        )
    return {
        "world": {
            "height": size,
            "width": size,
            "step_time": s.step_time_s,
            "collision_mode": "unobstructed_obstacles",
            "control_mode": "auto",
        },
        "robot": [robot],
        "obstacle": obstacles or None,
    }


def _make_irsim(config: dict[str, Any]):
    """A headless IR-SIM env from a config dict, with its import chatter and logger silenced."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    with contextlib.redirect_stdout(io.StringIO()):  # irsim prints backend probing on import
        import irsim
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "dclpp_world.yaml")
        with open(path, "w") as f:
            yaml.safe_dump(config, f)
        # ERROR: IR-SIM's per-step warnings (velocity clipping, collisions) cost ~3 %.
        return irsim.make(
            path, disable_all_plot=True, display=False, headless=True, log_level="ERROR"
        )


class SimWorld:
    """One IR-SIM world of a scenario structure; `load(layout)` mutates it in place (~15 ms).

    Two patches, both per instance: obstacles keep their geometry inside the world and their
    speed under their preferred speed norm; the FMCW lidar's per-beam hit resolution is replaced
    by a vectorised equivalent (IR-SIM's own noise is off) that also records each hit object's
    world velocity, `hit_velocity_xy` (N, 2), the oracle G2 needs.
    """

    def __init__(self, scenario: ScenarioConfig):
        self.structure = _structure(scenario)
        self.world_size_m = scenario.world_size_m
        self.sim = _make_irsim(world_config(scenario))
        self.robot = self.sim.robot
        self.obstacles = list(self.sim.obstacle_list)
        self.lidar = self.robot.lidar
        self.owner: object | None = None
        self.layout: TaskLayout | None = None
        n = len(self.obstacles)
        self._speed = np.zeros(n)
        self._margin = np.zeros(n)
        for i, obj in enumerate(self.obstacles):
            self._patch_obstacle(i, obj)
        self.hit_velocity_xy = np.zeros((self.lidar.number, 2))
        self._stock_resolve_hits = self.lidar._resolve_hits
        self.fast_hits = True
        self.lidar._resolve_hits = self._resolve_hits
        self._command = np.zeros((2, 1))

    def _patch_obstacle(self, i: int, obj) -> None:
        keep_state, behave = obj.mid_process, obj.gen_behavior_vel
        size, speed, margin = self.world_size_m, self._speed, self._margin

        def mid_process(state):
            state = keep_state(state)
            m = margin[i]
            state[0, 0] = min(max(state[0, 0], m), size - m)
            state[1, 0] = min(max(state[1, 0], m), size - m)
            return state

        def gen_behavior_vel(velocity=None):
            v = behave(velocity)
            norm = math.hypot(v[0, 0], v[1, 0])
            if norm > speed[i]:
                v = v * (speed[i] / norm)
            return v

        obj.mid_process = mid_process
        obj.gen_behavior_vel = gen_behavior_vel

    def use_fast_hits(self, on: bool) -> None:
        """Switch between the vectorised hit resolution (default) and IR-SIM's stock one."""
        self.fast_hits = on
        self.lidar._resolve_hits = self._resolve_hits if on else self._stock_resolve_hits

    def _resolve_hits(self, ranges, hit_object_indices, directions, detected_objects) -> None:
        """FMCWLidar2D._resolve_hits without noise, vectorised, also recording hit velocities."""
        lidar = self.lidar
        hit = hit_object_indices >= 0
        in_band = hit & (ranges <= lidar.range_max)
        blind = in_band & (ranges < lidar.range_min)
        valid = in_band & ~blind
        lidar.range_data[blind] = lidar.range_min
        lidar.range_data[valid] = ranges[valid]
        lidar.valid[:] = valid
        hv = self.hit_velocity_xy
        hv.fill(0.0)
        if detected_objects and valid.any():
            velocities = np.array([obj.velocity_xy[:2, 0] for obj in detected_objects])
            hv[valid] = velocities[hit_object_indices[valid]]
            relative = hv[valid] - lidar._sensor_velocity_xy()
            d = directions[valid]
            lidar.radial_velocity[valid] = relative[:, 0] * d[:, 0] + relative[:, 1] * d[:, 1]

    def load(self, layout: TaskLayout, owner: object | None = None) -> None:
        """Put the world in the initial state of `layout`; reseeds IR-SIM's RNG with its seed."""
        self.sim.set_random_seed(layout.seed)
        for i, (obj, o) in enumerate(zip(self.obstacles, layout.obstacles, strict=True)):
            obj.set_original_geometry(shapely.Polygon(o.vertices))
            limit = np.array([[o.speed_mps], [o.speed_mps]])
            obj.vel_max, obj.vel_min = limit, -limit
            obj.info.vel_max, obj.info.vel_min = obj.vel_max, obj.vel_min
            obj.obj_behavior.behavior_dict["vxmax"] = o.speed_mps
            obj.obj_behavior.behavior_dict["vymax"] = o.speed_mps
            self._speed[i] = o.speed_mps
            self._margin[i] = o.radius_m
            obj.set_velocity([0.0, 0.0], init=True)
            obj.set_state([float(o.position[0]), float(o.position[1]), 0.0], init=True)
            obj.set_goal([float(o.goal[0]), float(o.goal[1]), 0.0], init=True)
        self.robot.info.acce = np.array([[layout.accel_v_mps2], [layout.accel_omega_radps2]])
        self.robot.set_velocity([0.0, 0.0], init=True)
        self.robot.set_state([float(v) for v in layout.start], init=True)
        self.robot.set_goal([float(layout.goal[0]), float(layout.goal[1]), 0.0], init=True)
        self.sim.reset()
        self.layout = layout
        self.owner = owner

    def step(self, v_mps: float, omega_radps: float) -> None:
        """Advance one step with the robot command (v, ω), already inside the accel window."""
        self._command[0, 0] = v_mps
        self._command[1, 0] = omega_radps
        self.sim.step(self._command)

    @property
    def robot_pose(self) -> tuple[float, float, float]:
        s = self.robot.state
        return float(s[0, 0]), float(s[1, 0]), float(s[2, 0])

    @property
    def robot_velocity(self) -> tuple[float, float]:
        v = self.robot.velocity
        return float(v[0, 0]), float(v[1, 0])

    @property
    def collided(self) -> bool:
        return bool(self.robot.collision)

    def obstacle_states(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True (n, 2) centres [m], (n, 2) velocities [m/s], world frame, and (n,) circumscribed
        radii [m] of the obstacles now: the privileged avoider's view (no policy sees it)."""
        n = len(self.obstacles)
        centres, velocities = np.empty((n, 2)), np.empty((n, 2))
        for i, obj in enumerate(self.obstacles):
            centres[i] = obj.state[:2, 0]
            velocities[i] = obj.velocity_xy[:2, 0]
        return centres, velocities, self._margin.copy()


_WORLDS: dict[tuple, SimWorld] = {}


def shared_world(scenario: ScenarioConfig) -> SimWorld:
    """This process's world for the scenario's structure, built on first use."""
    key = _structure(scenario)
    world = _WORLDS.get(key)
    if world is None:
        world = _WORLDS[key] = SimWorld(scenario)
    return world


# ------------------------------------------------------------------------------------- TorchRL


def state_vector(
    pose, velocity, goal, scenario: ScenarioConfig, accel_v_mps2: float, accel_omega_radps2: float
) -> np.ndarray:
    """s of eq. (2): [d_g, φ_g, v, ω, v_max, ω_max, a_v,max, a_ω,max], (8,) float32; φ_g is the
    goal bearing in the body frame, wrapped to [-π, π)."""
    x, y, yaw = pose
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    return np.array(
        [
            math.hypot(dx, dy),
            wrap_to_pi(math.atan2(dy, dx) - yaw),
            velocity[0],
            velocity[1],
            scenario.v_max_mps,
            scenario.omega_max_radps,
            accel_v_mps2,
            accel_omega_radps2,
        ],
        dtype=np.float32,
    )


_TRUE, _FALSE = torch.tensor([True]), torch.tensor([False])


def _flag(value: bool, device) -> torch.Tensor:
    """A fresh (1,) bool tensor (cloning a constant is ~3x cheaper than torch.tensor)."""
    return (_TRUE if value else _FALSE).clone().to(device)


class _Episode:
    """Per-episode counters, kept off the env: EnvBase/nn.Module attribute writes cost ~7 µs."""

    __slots__ = (
        "steps",
        "path_length_m",
        "last_xy",
        "goal_distance_m",
        "events",
        "last_ranges",
        "last_valid",
    )

    def __init__(self) -> None:
        self.steps = 0
        self.path_length_m = 0.0
        self.last_xy = (0.0, 0.0)
        self.goal_distance_m = 0.0
        self.events = (False, False, False, False)
        self.last_ranges: np.ndarray | None = None
        self.last_valid: np.ndarray | None = None


class NavEnv(EnvBase):
    """TorchRL env of the §IV-A task: keys "points" (n_bins, C), "state" (8,), "action" (2,) in
    [-1, 1], ("next", "reward") (1,), "terminated", "truncated", "done", and per-step info
    "arrived", "collided", "left_world" (1,) bool.

        env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed, actor_id=k)
        td = env.reset()                      # next training task of actor k's stream
        td = env.reset_task(validation_tasks()[0])
        td = env.step(td.set("action", torch.zeros(2)))

    Actor processes: set OPENBLAS_NUM_THREADS=1 before numpy is imported and call
    torch.set_num_threads(1) (two BLAS threads per core make the step rate swing 3x), and run one
    world per process (IR-SIM's RNG is process-global; NavEnvs of one process share the world and
    must be used one at a time). A reset without "task_seed" takes the next task of the stream
    `training_task_seed(run_seed, actor_id, k)`; with one, that task (validation seeds keep their
    split's L; an optional "task_speed_limit_mps" overrides L). `env.sim` is the IR-SIM env (for
    rendering), `env.world` the `SimWorld`, `env.layout` the current `TaskLayout`.
    """

    def __init__(
        self,
        scenario: ScenarioConfig,
        observation: ObservationConfig,
        *,
        run_seed: int = 0,
        actor_id: int = 0,
        task_stream: int = 0,
        device="cpu",
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        self.scenario_config = scenario
        self.obs_config = observation
        self.run_seed = int(run_seed)
        self.actor_id = int(actor_id)
        self.task_stream = int(task_stream)
        self.episode_index = 0
        self.world = shared_world(scenario)
        self._variant = observation.variant
        self._footprint = geometry.Rectangle(
            scenario.robot_half_length_m, scenario.robot_half_width_m
        )
        self._angles = np.asarray(self.world.lidar.angle_list, dtype=np.float64).copy()
        self._make_specs(observation.n_bins, VARIANT_CHANNELS[observation.variant])
        self.layout: TaskLayout | None = None
        self._task = TaskSpec(0, None)
        self._noise_rng = _stream(0, _NOISE_STREAM)
        self._pending_layout: TaskLayout | None = None
        self._episode = _Episode()

    def _make_specs(self, n_bins: int, channels: int) -> None:
        d = self.device
        flag = Categorical(n=2, shape=(1,), dtype=torch.bool, device=d)
        self.observation_spec = Composite(
            points=Unbounded(shape=(n_bins, channels), dtype=torch.float32, device=d),
            state=Unbounded(shape=(STATE_DIM,), dtype=torch.float32, device=d),
            arrived=flag.clone(),
            collided=flag.clone(),
            left_world=flag.clone(),
            device=d,
        )
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(2,), dtype=torch.float32, device=d)
        self.reward_spec = Unbounded(shape=(1,), dtype=torch.float32, device=d)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), device=d
        )

    @property
    def sim(self):
        """The IR-SIM environment object (renderer hook)."""
        return self.world.sim

    def _set_seed(self, seed: int | None) -> None:
        self.run_seed = int(seed or 0)
        self.episode_index = 0

    @property
    def last_ranges(self) -> np.ndarray | None:
        """(N,) noisy ranges of the latest scan [m] (what the observation was built from)."""
        return self._episode.last_ranges

    @property
    def last_valid(self) -> np.ndarray | None:
        """(N,) validity of the latest noisy scan."""
        return self._episode.last_valid

    # -- reset
    def reset_task(self, task: TaskSpec | int) -> TensorDict:
        """Reset to a given task (a TaskSpec, or a seed: see `task_for_seed`)."""
        task = task if isinstance(task, TaskSpec) else task_for_seed(int(task))
        source = {"task_seed": torch.tensor(task.seed, dtype=torch.int64)}
        if task.speed_limit_mps is not None:
            source["task_speed_limit_mps"] = torch.tensor(float(task.speed_limit_mps))
        return self.reset(TensorDict(source, batch_size=[]))

    def reset_layout(self, layout: TaskLayout) -> TensorDict:
        """Reset to a hand-made layout (tests, replays); its `seed` seeds IR-SIM and the noise."""
        if len(layout.obstacles) != len(self.world.obstacles):
            raise ValueError(
                f"layout has {len(layout.obstacles)} obstacles, the world "
                f"{len(self.world.obstacles)}"
            )
        self._pending_layout = layout
        try:
            return self.reset()
        finally:
            self._pending_layout = None

    def _next_task(self, tensordict: TensorDict | None) -> TaskSpec:
        seed = tensordict.get("task_seed", None) if tensordict is not None else None
        if seed is None:
            task = TaskSpec(
                training_task_seed(
                    self.run_seed, self.actor_id, self.episode_index, self.task_stream
                )
            )
            self.episode_index += 1
            return task
        task = task_for_seed(int(seed))
        limit = tensordict.get("task_speed_limit_mps", None)
        if limit is not None:
            task = TaskSpec(task.seed, float(limit))
        return task

    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        layout = self._pending_layout
        if layout is None:
            self._task = self._next_task(tensordict)
            layout = sample_task(self.scenario_config, self._task)
        else:
            self._task = TaskSpec(layout.seed, layout.speed_limit_mps)
        self.world.load(layout, owner=self)
        self.layout = layout
        self._noise_rng = _stream(layout.seed, _NOISE_STREAM)
        ep = self._episode = _Episode()
        pose = self.world.robot_pose
        ep.last_xy = pose[:2]
        state = state_vector(
            pose,
            (0.0, 0.0),
            layout.goal,
            self.scenario_config,
            layout.accel_v_mps2,
            layout.accel_omega_radps2,
        )
        ep.goal_distance_m = math.hypot(layout.goal[0] - pose[0], layout.goal[1] - pose[1])
        d = self.device
        no = _flag(False, d)
        return TensorDict(
            {
                "points": torch.from_numpy(self._observe(pose)).to(d),
                "state": torch.from_numpy(state).to(d),
                "arrived": no,
                "collided": no.clone(),
                "left_world": no.clone(),
                "done": no.clone(),
                "terminated": no.clone(),
                "truncated": no.clone(),
            },
            batch_size=[],
            device=d,
        )

    # -- step
    def _step(self, tensordict: TensorDict) -> TensorDict:
        s = self.scenario_config
        action = tensordict.get("action").detach().cpu().numpy()
        return self.step_velocity(*velocity_targets(action, s.v_max_mps, s.omega_max_radps))

    def step_velocity(self, v_t: float, w_t: float) -> TensorDict:
        """One step toward the velocity targets (v_t [m/s], ω_t [rad/s]), as `_step` after it
        maps the action; returns the next-step TensorDict (a deployed robot's commands enter
        here, see `sim_robot.py`)."""
        world, s = self.world, self.scenario_config
        if world.owner is not self:
            raise RuntimeError(
                "the shared IR-SIM world was reset by another NavEnv of this "
                "process; reset this env before stepping it"
            )
        layout = self.layout
        v_now, w_now = world.robot_velocity
        v = accel_bounded(v_t, v_now, layout.accel_v_mps2, s.step_time_s, 0.0, s.v_max_mps)
        w = accel_bounded(
            w_t,
            w_now,
            layout.accel_omega_radps2,
            s.step_time_s,
            -s.omega_max_radps,
            s.omega_max_radps,
        )
        world.step(v, w)
        ep = self._episode
        ep.steps += 1

        pose = world.robot_pose
        ep.path_length_m += math.hypot(pose[0] - ep.last_xy[0], pose[1] - ep.last_xy[1])
        ep.last_xy = pose[:2]
        previous = ep.goal_distance_m
        ep.goal_distance_m = math.hypot(layout.goal[0] - pose[0], layout.goal[1] - pose[1])
        events = step_events(
            ep.goal_distance_m,
            world.collided,
            pose[0],
            pose[1],
            world_size_m=s.world_size_m,
            goal_threshold_m=s.goal_threshold_m,
            step_count=ep.steps,
            max_steps=s.max_steps,
        )
        ep.events = (events.arrived, events.collided, events.left_world, events.truncated)
        r = step_reward(previous, ep.goal_distance_m, events)
        state = state_vector(
            pose,
            world.robot_velocity,
            layout.goal,
            s,
            layout.accel_v_mps2,
            layout.accel_omega_radps2,
        )
        d = self.device
        return TensorDict(
            {
                "points": torch.from_numpy(self._observe(pose)).to(d),
                "state": torch.from_numpy(state).to(d),
                "reward": torch.from_numpy(np.array([r], np.float32)).to(d),
                "done": _flag(events.done, d),
                "terminated": _flag(events.terminated, d),
                "truncated": _flag(events.truncated, d),
                "arrived": _flag(events.arrived, d),
                "collided": _flag(events.collided, d),
                "left_world": _flag(events.left_world, d),
            },
            batch_size=[],
            device=d,
        )

    def _observe(self, pose) -> np.ndarray:
        """Noisy scan -> the variant's (n_bins, C) float32 point features."""
        s, lidar = self.scenario_config, self.world.lidar
        ranges, valid = add_range_noise(
            lidar.range_data,
            lidar.valid,
            self._noise_rng,
            uniform_m=s.range_noise_uniform_m,
            relative_std=s.range_noise_relative_std,
            range_min_m=s.lidar_range_min_m,
            range_max_m=s.lidar_range_max_m,
        )
        self._episode.last_ranges, self._episode.last_valid = ranges, valid
        radial = relative = None
        if self._variant == "f1":
            radial = np.where(valid, lidar.radial_velocity, 0.0)
        elif self._variant == "g2":
            relative = self.relative_velocity_body(pose, valid)
        return observation.observe(
            self._variant, ranges, self._angles, valid, radial, relative, **self._pooling()
        )

    def _pooling(self) -> dict[str, Any]:
        return {
            "n_bins": self.obs_config.n_bins,
            "range_max": self.scenario_config.lidar_range_max_m,
            "footprint": self._footprint,
            "rule": self.obs_config.pooling_rule,
        }

    def empty_points(self) -> np.ndarray:
        """The (n_bins, C) "points" of a scan with every bin empty (no obstacle in range)."""
        return observation.empty_scan(self._variant, self._angles, **self._pooling())

    def relative_velocity_body(self, pose, valid: np.ndarray) -> np.ndarray:
        """(N, 2) oracle R_WB^T (v_obj - v_robot) per beam, zero where `valid` is False."""
        world = self.world
        if not world.fast_hits:
            raise RuntimeError("oracle hit velocities need SimWorld.use_fast_hits(True)")
        rel = world.hit_velocity_xy - world.robot.velocity_xy[:2, 0]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        out = np.empty_like(rel)
        out[:, 0] = c * rel[:, 0] + s * rel[:, 1]
        out[:, 1] = -s * rel[:, 0] + c * rel[:, 1]
        out[~valid] = 0.0
        return out

    def episode_summary(self) -> dict[str, Any]:
        """The current (or just ended) episode, for the evaluator and the actor's statistics."""
        ep = self._episode
        arrived, collided, left, truncated = ep.events
        return {
            "task_seed": int(self._task.seed),
            "speed_limit_mps": float(self.layout.speed_limit_mps) if self.layout else None,
            "steps": ep.steps,
            "time_s": ep.steps * self.scenario_config.step_time_s,
            "path_length_m": ep.path_length_m,
            "arrived": arrived,
            "collided": collided,
            "left_world": left,
            "truncated": truncated,
        }


__all__ = [
    "CALIBRATION_FIRST_SEED",
    "NavEnv",
    "ObstacleLayout",
    "SimWorld",
    "TaskLayout",
    "TaskSpec",
    "accel_bounded",
    "add_range_noise",
    "is_validation_seed",
    "sample_task",
    "seeded_tasks",
    "shared_world",
    "state_vector",
    "task_for_seed",
    "training_task_seed",
    "validation_tasks",
    "velocity_targets",
    "world_config",
]
