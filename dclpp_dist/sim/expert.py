"""PID expert for the warm-start episodes (§IV-A: "A PID controller supplies the first 101 ...").

It reads only the state vector s of eq. (2), [d_g, φ_g, v, ω, v_max, ω_max, a_v,max, a_ω,max],
and returns a normalised action (a_v, a_ω) in [-1, 1]^2 that NavEnv maps to velocity targets. No
obstacle avoidance. A PID loop on the goal bearing φ_g sets ω; both commands are capped by their
braking curves sqrt(2 a |e|) so that slow per-episode accelerations (down to π/6 rad/s^2 and
0.5 m/s^2) neither overshoot the heading nor the goal; the robot drives only roughly facing the
goal, scaled by cos φ_g.

    expert = PIDExpert()
    expert.reset()                      # at every episode start
    action = expert.act(td["state"].numpy())
"""

from __future__ import annotations

import math

import numpy as np


class PIDExpert:
    """Goal-seeking PID controller on the state vector; `act(state (8,)) -> action (2,)`."""

    def __init__(
        self,
        kp: float = 2.5,
        ki: float = 0.05,
        kd: float = 0.2,
        dt_s: float = 0.1,
        drive_bearing_rad: float = math.pi / 3,
        integral_limit: float = 1.0,
    ):
        self.kp, self.ki, self.kd = kp, ki, kd
        self.dt_s = dt_s
        self.drive_bearing_rad = drive_bearing_rad
        """Beyond this goal bearing the robot turns in place [rad]."""
        self.integral_limit = integral_limit
        self.reset()

    def reset(self) -> None:
        """Forget the integral and derivative history (call at every episode start)."""
        self._integral = 0.0
        self._previous: float | None = None

    def act(self, state: np.ndarray) -> np.ndarray:
        """Normalised (a_v, a_ω) in [-1, 1]^2, float32 (2,), for the state s of eq. (2)."""
        d, phi, _v, _w, v_max, w_max, a_v, a_w = (float(x) for x in np.asarray(state)[:8])
        self._integral = min(
            max(self._integral + phi * self.dt_s, -self.integral_limit), self.integral_limit
        )
        derivative = 0.0 if self._previous is None else (phi - self._previous) / self.dt_s
        self._previous = phi
        w_cmd = self.kp * phi + self.ki * self._integral + self.kd * derivative
        w_cap = min(w_max, math.sqrt(2.0 * a_w * abs(phi)))
        w_cmd = min(max(w_cmd, -w_cap), w_cap)

        v_cmd = 0.0
        if abs(phi) < self.drive_bearing_rad:
            v_cmd = min(v_max, math.sqrt(2.0 * a_v * d)) * math.cos(phi)
        a_v_out = 2.0 * v_cmd / v_max - 1.0 if v_max > 0 else -1.0
        a_w_out = w_cmd / w_max if w_max > 0 else 0.0
        return np.clip(np.array([a_v_out, a_w_out], dtype=np.float32), -1.0, 1.0)


__all__ = ["PIDExpert"]
