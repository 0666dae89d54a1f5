"""The drive node's core: robot messages in, velocity commands out; no transport, no clock.

Builds the observation exactly as `NavEnv` does (`observation.observe` on the scan, eq. (2)'s
`env.state_vector` from odometry and goal), runs the exported policy and maps its action with
`env.velocity_targets` (v in [0, v_max], ω in [-ω_max, ω_max]). The caller passes `now_s`
(monotonic seconds), so tests drive it with a fake clock.

Safety: a scan answered while there is no goal, no odometry, or odometry older than
`odometry_timeout_s` gets a zero command with that reason; `tick(now_s)` returns a zero command
every `stop_repeat_s` while no scan came for `scan_timeout_s`. A malformed frame is counted by
reason and ignored, never raised.

    core = DriveCore(OnnxPolicy.load("policy.onnx"), DriveSettings())
    core.on_frame("odom", payload, now)          # None
    cmd = core.on_frame("scan", payload, now)    # a Command (or None if the frame was bad)
    cmd = core.tick(now)                         # a safety stop, or None
    core.status(now)                             # the status key's JSON object
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from dclpp_dist.sim import observation
from dclpp_dist.sim.geometry import Rectangle
from dclpp_dist.transport.codec import CodecError
from dclpp_dist.transport.drive_messages import (
    Command,
    Goal,
    Odometry,
    Scan,
    decode_goal,
    decode_odometry,
    decode_scan,
)

DRIVE_STATUS_SCHEMA = 1
STOP_REASONS = (
    "no_scan",
    "scan_timeout",
    "no_odometry",
    "stale_odometry",
    "no_goal",
    "policy_error",
    "shutdown",
)
"""Every `Command.reason` / status `reason` of a safety stop."""
_LATENCY_WINDOW = 1000


@dataclass(frozen=True)
class DriveSettings:
    """Safety limits and robot constants of a drive node."""

    scan_timeout_s: float = 0.3
    """Stop when no scan came for this long [s]."""
    odometry_timeout_s: float = 0.3
    """Stop when the newest odometry is older than this at a scan [s]."""
    stop_repeat_s: float = 0.1
    """Repeat the zero command this often while stopped for lack of scans [s]."""
    accel_v_max_mps2: float | None = None
    """a_v,max of eq. (2) when the goal carries none; None: the training range's midpoint."""
    accel_omega_max_radps2: float | None = None
    """a_ω,max of eq. (2) when the goal carries none; None: the training range's midpoint."""


class DriveCore:
    """Observation, policy and safety rules of one robot (see the module docstring)."""

    def __init__(self, policy, settings: DriveSettings = DriveSettings()) -> None:
        from dclpp_dist.sim.env import (  # pure; env imports irsim lazily
            state_vector,
            velocity_targets,
        )

        self._state_vector, self._velocity_targets = state_vector, velocity_targets
        self.policy = policy
        self.settings = settings
        sc = policy.sidecar
        self.variant = sc["variant"]
        self.beams = int(sc["sensor"]["beams"])
        self.angles_rad = policy.angles_rad
        self.footprint = Rectangle(
            float(sc["footprint"]["half_length_m"]), float(sc["footprint"]["half_width_m"])
        )
        self.sensor_pose = tuple(float(v) for v in sc["sensor"]["pose_body"])
        self.range_max_m = float(sc["sensor"]["range_max_m"])
        self.n_bins = int(sc["n_bins"])
        self.rule = sc["pooling_rule"]
        self.v_max_mps = float(sc["v_max_mps"])
        self.omega_max_radps = float(sc["omega_max_radps"])
        self._limits = SimpleNamespace(
            v_max_mps=self.v_max_mps, omega_max_radps=self.omega_max_radps
        )
        self.default_accel = (
            settings.accel_v_max_mps2 or sum(sc["accel_v_range_mps2"]) / 2,
            settings.accel_omega_max_radps2 or sum(sc["accel_omega_range_radps2"]) / 2,
        )
        self.odometry: Odometry | None = None
        self.odometry_time_s: float | None = None
        self.goal: Goal | None = None
        self.last_scan_time_s: float | None = None
        self.started_s: float | None = None
        self.command_seq = 0
        self.scans = self.commands = self.stops = self.scans_skipped = 0
        self.malformed: collections.Counter[str] = collections.Counter()
        self.state = "stopped"
        self.reason: str | None = "no_scan"
        self._last_stop_s = -math.inf
        self._compute_s: collections.deque[float] = collections.deque(maxlen=_LATENCY_WINDOW)

    # ---- frames --------------------------------------------------------------------------------

    def on_frame(self, channel: str, payload: bytes, now_s: float) -> Command | None:
        """Decode and handle one frame of `channel` ("scan", "odom", "goal"); never raises."""
        message = self.decode(channel, payload, now_s)
        return None if message is None else self.handle(channel, message, now_s)

    def decode(self, channel: str, payload: bytes, now_s: float):
        """The Scan, Odometry or Goal in `payload`, checked against the policy; None (counted
        in `malformed` by reason) if it is malformed or does not fit."""
        self._start(now_s)
        try:
            if channel == "scan":
                return self._check_scan(decode_scan(payload))
            if channel == "odom":
                return decode_odometry(payload)
            if channel == "goal":
                return decode_goal(payload)
            self.malformed["unknown_channel"] += 1
        except CodecError as exc:
            self.malformed[exc.reason] += 1
        return None

    def handle(self, channel: str, message, now_s: float) -> Command | None:
        """Act on a decoded message: a Command for a scan, None otherwise; never raises."""
        if channel == "scan":
            try:
                return self.on_scan(message, now_s)
            except Exception:  # noqa: BLE001 -- a scan that passed the checks must not kill it
                self.malformed["unusable_scan"] += 1
                return self._stop(message.seq, message.stamp_s, "policy_error", now_s)
        if channel == "odom":
            self.on_odometry(message, now_s)
        else:
            self.on_goal(message)
        return None

    def _check_scan(self, scan: Scan) -> Scan | None:
        if scan.ranges_m.shape[0] != self.beams:
            self.malformed["beam_count"] += 1
            return None
        if self.variant == "f1" and scan.radial_velocity_mps is None:
            self.malformed["missing_radial_velocity"] += 1
            return None
        if self.variant == "g2" and scan.relative_velocity_body_mps is None:
            self.malformed["missing_relative_velocity"] += 1
            return None
        return scan

    def on_odometry(self, odom: Odometry, now_s: float) -> None:
        self.odometry, self.odometry_time_s = odom, now_s

    def on_goal(self, goal: Goal) -> None:
        self.goal = goal

    def on_scan(self, scan: Scan, now_s: float) -> Command:
        """The command answering a checked `scan` (a stop if goal or odometry is missing)."""
        self._start(now_s)
        radial = scan.radial_velocity_mps if self.variant == "f1" else None
        relative = scan.relative_velocity_body_mps if self.variant == "g2" else None
        self.scans += 1
        self.last_scan_time_s = now_s
        if self.goal is None:
            return self._stop(scan.seq, scan.stamp_s, "no_goal", now_s)
        if self.odometry is None:
            return self._stop(scan.seq, scan.stamp_s, "no_odometry", now_s)
        if now_s - self.odometry_time_s > self.settings.odometry_timeout_s:
            return self._stop(scan.seq, scan.stamp_s, "stale_odometry", now_s)
        points = observation.observe(
            self.variant,
            scan.ranges_m,
            self.angles_rad,
            scan.valid,
            radial,
            relative,
            n_bins=self.n_bins,
            range_max=self.range_max_m,
            sensor_pose=self.sensor_pose,
            footprint=self.footprint,
            rule=self.rule,
        )
        o, g = self.odometry, self.goal
        accel_v = g.accel_v_max_mps2 or self.default_accel[0]
        accel_w = g.accel_omega_max_radps2 or self.default_accel[1]
        state = self._state_vector(
            (o.x_m, o.y_m, o.yaw_rad),
            (o.v_mps, o.omega_radps),
            (g.x_m, g.y_m),
            self._limits,
            accel_v,
            accel_w,
        )
        try:
            v, w = self._velocity_targets(
                self.policy.act(points, state), self.v_max_mps, self.omega_max_radps
            )
        except ValueError:  # a non-finite action
            return self._stop(scan.seq, scan.stamp_s, "policy_error", now_s)
        self.state, self.reason = "driving", None
        return self._command(scan.seq, scan.stamp_s, v, w, False, None)

    # ---- time ----------------------------------------------------------------------------------

    def tick(self, now_s: float) -> Command | None:
        """A zero command while no scan came for `scan_timeout_s` (every `stop_repeat_s`)."""
        self._start(now_s)
        last = self.last_scan_time_s if self.last_scan_time_s is not None else self.started_s
        if now_s - last <= self.settings.scan_timeout_s:
            return None
        if self.state == "stopped" and now_s - self._last_stop_s < self.settings.stop_repeat_s:
            return None
        reason = "no_scan" if self.last_scan_time_s is None else "scan_timeout"
        return self._stop(-1, now_s, reason, now_s)

    def shutdown(self, now_s: float) -> Command:
        """The last command of a node going down: zero velocity."""
        return self._stop(-1, now_s, "shutdown", now_s)

    def record_compute(self, seconds: float) -> None:
        """Time from a scan frame's arrival to its command's publication [s] (the shell's clock)."""
        self._compute_s.append(seconds)

    # ---- status --------------------------------------------------------------------------------

    def status(self, now_s: float) -> dict[str, Any]:
        """The status key's JSON object (schema DRIVE_STATUS_SCHEMA)."""
        sc = self.policy.sidecar
        compute = np.asarray(self._compute_s) * 1e3
        return {
            "schema": DRIVE_STATUS_SCHEMA,
            "state": self.state,
            "reason": self.reason,
            "variant": self.variant,
            "checkpoint_step": sc["checkpoint_step"],
            "scans": self.scans,
            "commands": self.commands,
            "stops": self.stops,
            "scans_skipped": self.scans_skipped,
            "malformed": int(sum(self.malformed.values())),
            "malformed_by_reason": dict(sorted(self.malformed.items())),
            "has_goal": self.goal is not None,
            "has_odometry": self.odometry is not None,
            "scan_age_s": None if self.last_scan_time_s is None else now_s - self.last_scan_time_s,
            "compute_ms_p50": float(np.percentile(compute, 50)) if compute.size else None,
            "compute_ms_max": float(compute.max()) if compute.size else None,
        }

    # ---- helpers -------------------------------------------------------------------------------

    def _start(self, now_s: float) -> None:
        if self.started_s is None:
            self.started_s = now_s

    def _stop(self, scan_seq: int, stamp_s: float, reason: str, now_s: float) -> Command:
        self.state, self.reason = "stopped", reason
        self.stops += 1
        self._last_stop_s = now_s
        return self._command(scan_seq, stamp_s, 0.0, 0.0, True, reason)

    def _command(
        self, scan_seq: int, stamp_s: float, v: float, w: float, stop: bool, reason: str | None
    ) -> Command:
        cmd = Command(
            seq=self.command_seq,
            scan_seq=scan_seq,
            stamp_s=stamp_s,
            v_mps=v,
            omega_radps=w,
            stop=stop,
            reason=reason,
        )
        self.command_seq += 1
        self.commands += 1
        return cmd


__all__ = ["DRIVE_STATUS_SCHEMA", "DriveCore", "DriveSettings", "STOP_REASONS"]
