"""Privileged avoider: a sampling (dynamic-window style) planner over (v, ω) targets that sees the
true obstacle states. A baseline of the results table, never a policy input.

Every control step each candidate target (v_c, ω_c) -- a grid over [0, v_max] x [-ω_max, ω_max]
plus, per grid speed, the goal-seeking turn rate clip(k φ_g, ±ω_max) -- is rolled out for
`horizon_s` with the env's own dynamics (`rollout`: `env.accel_bounded`, then IR-SIM's
forward-Euler diff drive), so the rollout respects the episode's acceleration window exactly:

    v_{k+1} = clip(v_c, v_k - a_v dt, v_k + a_v dt),  ω_{k+1} likewise with a_ω
    x_{k+1} = x_k + v_{k+1} cos θ_k dt,  y_{k+1} = y_k + v_{k+1} sin θ_k dt,  θ_{k+1} = θ_k + ω_{k+1} dt

Obstacles move on at their current velocity, each as its circumscribed disc (centre c_j, radius
r_j, conservative for polygons), grown with the time ahead and the obstacle's speed because RVO
obstacles turn (toward a new wander goal, or away from each other and the robot):

    r_j(t_k) = r_j + min(g |u_j| t_k, cap)      (g = speed_margin_gain, cap = speed_margin_cap_m)

The clearance of the footprint B = [-a, a] x [-b, b] to a disc whose centre lies at body
position p is dist(p, B) - r_j(t_k) (eqs. 3-4). A rollout *hits* at its
first step k >= 1 where min_j (dist(p_j, B) - r_j(t_k)) < margin_m, or where the robot centre comes
within margin_m of the world border, unless it reached the goal (d_g < goal_threshold) earlier.
The score of a candidate is

    J = (d_g(0) - min_{k < hit} d_g(k)) + w_heading cos φ_g(end) + w_clear min(d_min, cap) / cap
        - collision_penalty (1 - (k_hit - 1) / K)      (the last term only if it hits)

with d_min the least clearance before the hit and φ_g(end) the goal bearing at the last step
before the rollout ended (hit or arrived). The highest J wins (the first on ties): with the
default penalty every candidate that stays clear beats every one that hits, and a later hit
beats an earlier one (brake, turn away, postpone).

    avoider = Avoider()
    v_t, w_t = avoider.plan(robot, obstacles)    # targets [m/s], [rad/s]
    action = avoider.act(robot, obstacles)       # the same as a normalised action in [-1, 1]^2
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dclpp_dist.sim.geometry import Rectangle, clearance_xy


@dataclass(frozen=True)
class AvoiderParams:
    """Candidate grid, horizon and score weights of the planner.

    Margin, clearance weight and cap were chosen on development seeds (5,100,001-5,100,024, 40
    obstacles; neither validation nor calibration seeds) among four settings, by success:
    margin 0.1 m, w_clear 0.3, cap 0.5 m (the first planner) 14/24; these 16/24; these with a
    2 s horizon 15/24; margin 0.15 m with speed_margin_gain 0.15 15/24. All within noise of one
    another: the planner collides mostly when every candidate hits (boxed in by obstacles
    that do not see the robot, up to 3 m/s against its 1 m/s)."""

    n_speeds: int = 6
    """Linear speed targets, evenly spaced over [0, v_max]."""
    n_turn_rates: int = 21
    """Turn rate targets, evenly spaced over [-ω_max, ω_max]."""
    goal_turn_gain: float = 2.5
    """k of the extra goal-seeking candidates ω = clip(k φ_g, ±ω_max) [1/s]."""
    horizon_s: float = 3.0
    """Rollout length [s]."""
    margin_m: float = 0.25
    """Clearance below which a rollout counts as a hit [m]."""
    w_heading: float = 0.2
    """Weight of cos(goal bearing) at the rollout's end."""
    w_clear: float = 1.0
    """Weight of the capped least clearance."""
    clear_cap_m: float = 1.0
    """Clearance beyond which more is worth nothing [m]."""
    collision_penalty: float = 100.0
    """Penalty of a hit at the first rollout step (falls linearly to 0 at the horizon)."""
    speed_margin_gain: float = 0.0
    """g: an obstacle's disc grows by g x (the distance it travels in t_k) [m/m]."""
    speed_margin_cap_m: float = 1.0
    """Most an obstacle's disc grows by its speed [m]."""


@dataclass(frozen=True)
class RobotView:
    """What the avoider knows of the robot: pose, velocity, goal and limits (world frame)."""

    pose: tuple[float, float, float]
    """x, y [m], yaw [rad]."""
    velocity: tuple[float, float]
    """v [m/s], ω [rad/s] now."""
    goal: tuple[float, float]
    """Goal x, y [m]."""
    accel_v_mps2: float
    accel_omega_radps2: float
    v_max_mps: float
    omega_max_radps: float
    half_length_m: float
    half_width_m: float
    step_time_s: float
    world_size_m: float
    goal_threshold_m: float


@dataclass(frozen=True)
class ObstacleView:
    """True obstacle states now, world frame: (n, 2) centres [m], (n, 2) velocities [m/s] and
    (n,) circumscribed radii [m]."""

    centres: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray

    @staticmethod
    def empty() -> ObstacleView:
        return ObstacleView(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0))


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def candidates(robot: RobotView, p: AvoiderParams) -> tuple[np.ndarray, np.ndarray]:
    """(C,) speed and (C,) turn rate targets: the grid, then the goal-seeking turn per speed."""
    speeds = np.linspace(0.0, robot.v_max_mps, p.n_speeds)
    rates = np.linspace(-robot.omega_max_radps, robot.omega_max_radps, p.n_turn_rates)
    v, w = (g.ravel() for g in np.meshgrid(speeds, rates, indexing="ij"))
    x, y, yaw = robot.pose
    bearing = _wrap(np.array(math.atan2(robot.goal[1] - y, robot.goal[0] - x) - yaw))
    w_goal = float(
        np.clip(p.goal_turn_gain * bearing, -robot.omega_max_radps, robot.omega_max_radps)
    )
    return np.concatenate([v, speeds]), np.concatenate([w, np.full(p.n_speeds, w_goal)])


def rollout(
    robot: RobotView, v_target: np.ndarray, w_target: np.ndarray, n_steps: int
) -> dict[str, np.ndarray]:
    """The env's dynamics under constant (C,) targets for `n_steps` steps: `x`, `y`, `yaw`, `v`,
    `w`, each (n_steps, C), row k-1 the state after step k (world frame [m], [rad], [m/s],
    [rad/s]). Each step is `env.accel_bounded` on v and ω, then IR-SIM's forward-Euler diff drive
    on the previous yaw."""
    dt = robot.step_time_s
    v_target = np.asarray(v_target, dtype=np.float64)
    w_target = np.asarray(w_target, dtype=np.float64)
    n_cand = v_target.shape[0]
    out = {key: np.empty((n_steps, n_cand)) for key in ("x", "y", "yaw", "v", "w")}
    x = np.full(n_cand, float(robot.pose[0]))
    y = np.full(n_cand, float(robot.pose[1]))
    yaw = np.full(n_cand, float(robot.pose[2]))
    v = np.full(n_cand, float(robot.velocity[0]))
    w = np.full(n_cand, float(robot.velocity[1]))
    dv, dw = robot.accel_v_mps2 * dt, robot.accel_omega_radps2 * dt
    w_max = robot.omega_max_radps
    for k in range(n_steps):
        v = np.clip(np.clip(v_target, v - dv, v + dv), 0.0, robot.v_max_mps)
        w = np.clip(np.clip(w_target, w - dw, w + dw), -w_max, w_max)
        x = x + v * np.cos(yaw) * dt
        y = y + v * np.sin(yaw) * dt
        yaw = yaw + w * dt
        for key, value in (("x", x), ("y", y), ("yaw", yaw), ("v", v), ("w", w)):
            out[key][k] = value
    return out


def rollout_clearance(
    robot: RobotView,
    obstacles: ObstacleView,
    x: np.ndarray,
    y: np.ndarray,
    yaw: np.ndarray,
    speed_margin_gain: float = 0.0,
    speed_margin_cap_m: float = 1.0,
) -> np.ndarray:
    """Least clearance [m] of the footprint at the (K, C) rollout poses to the obstacle discs,
    each moved on at its velocity for k steps and grown by min(g |u_j| t_k, cap):
    min_j dist(R(θ)^T (c_j(k) - p), B) - r_j(t_k), (K, C); +inf with no obstacle. Negative when
    a disc overlaps the footprint."""
    centres = np.asarray(obstacles.centres, dtype=np.float64).reshape(-1, 2)
    vel = np.asarray(obstacles.velocities, dtype=np.float64).reshape(-1, 2)
    radii = np.asarray(obstacles.radii, dtype=np.float64).reshape(-1)
    if not len(radii):
        return np.full(np.shape(x), np.inf)
    t = robot.step_time_s * np.arange(1, np.shape(x)[0] + 1)
    ox = centres[:, 0] + vel[:, 0] * t[:, None]  # (K, N)
    oy = centres[:, 1] + vel[:, 1] * t[:, None]
    rx, ry = ox[:, None, :] - x[..., None], oy[:, None, :] - y[..., None]  # (K, C, N)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    bx, by = c * rx + s * ry, -s * rx + c * ry
    footprint = Rectangle(robot.half_length_m, robot.half_width_m)
    grown = radii + np.minimum(
        speed_margin_gain * np.hypot(vel[:, 0], vel[:, 1]) * t[:, None], speed_margin_cap_m
    )  # (K, N)
    return (clearance_xy(bx, by, footprint) - grown[:, None, :]).min(axis=-1)


def score_candidates(
    robot: RobotView,
    obstacles: ObstacleView,
    v_target: np.ndarray,
    w_target: np.ndarray,
    p: AvoiderParams,
) -> dict[str, np.ndarray]:
    """Roll out each (C,) target pair; returns per candidate `score`, `hit_step` (K + 1 when
    none), `progress_m` and `min_clearance_m`, all (C,)."""
    n_steps = max(1, int(round(p.horizon_s / robot.step_time_s)))
    traj = rollout(robot, v_target, w_target, n_steps)
    x, y, yaw = traj["x"], traj["y"], traj["yaw"]
    clear = rollout_clearance(
        robot, obstacles, x, y, yaw, p.speed_margin_gain, p.speed_margin_cap_m
    )
    lo, hi = p.margin_m, robot.world_size_m - p.margin_m
    outside = (x < lo) | (x > hi) | (y < lo) | (y > hi)
    gx, gy = robot.goal
    goal_d = np.hypot(gx - x, gy - y)
    arrived = goal_d < robot.goal_threshold_m
    bad = (clear < p.margin_m) | outside
    # A step counts while nothing ended the rollout before it: no hit, no arrival.
    ended_before = np.zeros_like(bad)
    ended_before[1:] = np.cumsum(bad | arrived, axis=0)[:-1] > 0
    hit = bad & ~ended_before
    live = ~ended_before & ~hit
    n_cand = x.shape[1]
    hit_step = np.where(hit.any(axis=0), hit.argmax(axis=0) + 1, n_steps + 1)
    d0 = math.hypot(gx - robot.pose[0], gy - robot.pose[1])
    best_goal = np.minimum(d0, np.where(live, goal_d, np.inf).min(axis=0))
    min_clear = np.where(live, clear, np.inf).min(axis=0)
    # The rollout's end: its last live step (the start pose when the first step hits).
    last = np.where(live.any(axis=0), n_steps - 1 - live[::-1].argmax(axis=0), -1)
    cols = np.arange(n_cand)
    end_x = np.where(last >= 0, x[last, cols], robot.pose[0])
    end_y = np.where(last >= 0, y[last, cols], robot.pose[1])
    end_yaw = np.where(last >= 0, yaw[last, cols], robot.pose[2])
    heading = np.cos(_wrap(np.arctan2(gy - end_y, gx - end_x) - end_yaw))
    progress = d0 - best_goal
    capped = np.minimum(np.where(np.isfinite(min_clear), min_clear, p.clear_cap_m), p.clear_cap_m)
    penalty = np.where(
        hit_step <= n_steps, p.collision_penalty * (1.0 - (hit_step - 1) / n_steps), 0.0
    )
    score = progress + p.w_heading * heading + p.w_clear * capped / p.clear_cap_m - penalty
    return {
        "score": score,
        "hit_step": hit_step,
        "progress_m": progress,
        "min_clearance_m": min_clear,
    }


class Avoider:
    """The planner with its parameters; stateless between steps."""

    def __init__(self, params: AvoiderParams | None = None) -> None:
        self.params = params or AvoiderParams()

    def plan(self, robot: RobotView, obstacles: ObstacleView) -> tuple[float, float]:
        """The best (v_t [m/s], ω_t [rad/s]) target for this step."""
        v, w = candidates(robot, self.params)
        best = int(np.argmax(score_candidates(robot, obstacles, v, w, self.params)["score"]))
        return float(v[best]), float(w[best])

    def act(self, robot: RobotView, obstacles: ObstacleView) -> np.ndarray:
        """`plan` as a normalised action (a_v, a_ω) in [-1, 1]^2, float32 (2,): the inverse of
        `env.velocity_targets`."""
        v, w = self.plan(robot, obstacles)
        a_v = 2.0 * v / robot.v_max_mps - 1.0
        a_w = w / robot.omega_max_radps
        return np.clip(np.array([a_v, a_w], dtype=np.float32), -1.0, 1.0)


__all__ = [
    "Avoider",
    "AvoiderParams",
    "ObstacleView",
    "RobotView",
    "candidates",
    "rollout",
    "rollout_clearance",
    "score_candidates",
]
