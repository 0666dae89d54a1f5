"""A simulated robot for the drive node: a `NavEnv` task seen through the drive messages.

It produces what a real robot's bridge would publish (the noisy scan the env's observation is
built from, with F1's radial and G2's oracle relative velocities per beam, the odometry and the
goal with the episode's acceleration limits) and applies velocity commands through
`NavEnv.step_velocity`, the same acceleration window and physics as training and `evaluate`.

    robot = SimRobot(NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed))
    robot.start(task)
    goal = robot.goal()
    odom, scan = robot.odometry(seq, stamp_s), robot.scan(seq, stamp_s)
    done = robot.apply(cmd.v_mps, cmd.omega_radps)
    robot.summary()            # env.episode_summary(): outcome, steps, path length
    robot.path_xy              # [(x, y), ...] of the episode
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dclpp_dist.transport.drive_messages import Goal, Odometry, Scan


class SimRobot:
    """One NavEnv behind the drive node's message types."""

    def __init__(self, env) -> None:
        self.env = env
        self.done = True
        self.path_xy: list[tuple[float, float]] = []
        """Robot positions of the episode, start included [m]."""

    def start(self, task) -> None:
        """Reset to `task` (a TaskSpec or seed)."""
        self.env.reset_task(task)
        self.done = False
        self.path_xy = [self.env.world.robot_pose[:2]]

    def goal(self) -> Goal:
        layout = self.env.layout
        return Goal(
            x_m=float(layout.goal[0]),
            y_m=float(layout.goal[1]),
            accel_v_max_mps2=float(layout.accel_v_mps2),
            accel_omega_max_radps2=float(layout.accel_omega_radps2),
        )

    def odometry(self, seq: int, stamp_s: float) -> Odometry:
        x, y, yaw = self.env.world.robot_pose
        v, w = self.env.world.robot_velocity
        return Odometry(seq=seq, stamp_s=stamp_s, x_m=x, y_m=y, yaw_rad=yaw, v_mps=v, omega_radps=w)

    def scan(self, seq: int, stamp_s: float) -> Scan:
        """The scan the env's latest observation was built from (noise included)."""
        env = self.env
        valid = env.last_valid
        radial = np.where(valid, env.world.lidar.radial_velocity, 0.0)
        relative = env.relative_velocity_body(env.world.robot_pose, valid)
        return Scan(
            seq=seq,
            stamp_s=stamp_s,
            ranges_m=np.asarray(env.last_ranges, np.float64),
            valid=np.asarray(valid, bool),
            radial_velocity_mps=radial,
            relative_velocity_body_mps=relative,
        )

    def apply(self, v_mps: float, omega_radps: float) -> bool:
        """One step toward the commanded velocity; returns whether the episode ended."""
        if self.done:
            raise RuntimeError("SimRobot.apply after the episode ended; call start()")
        nxt = self.env.step_velocity(float(v_mps), float(omega_radps))
        self.done = bool(nxt["done"])
        self.path_xy.append(self.env.world.robot_pose[:2])
        return self.done

    def summary(self) -> dict[str, Any]:
        return dict(self.env.episode_summary())


__all__ = ["SimRobot"]
