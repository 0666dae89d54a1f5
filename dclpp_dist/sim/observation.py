"""Scan pooling (§III-B) and the raw point features of E3, B0, B0-Prec, F1 and G2 (eqs. 1-8).

Pure numpy. The learnable parts (reciprocal maps of eqs. 5 and 9, the warm-up factor λ of
eq. 7, the G2 fusion layer) belong to the policy network: F1 therefore returns the raw clearance
δ and gate g as separate channels, and G2 the raw future triplet f of eq. (8).

Pooling: N beams form `n_bins` contiguous sectors of N / n_bins beams in beam order. With
`rule="range"` (the paper's) the valid beam of minimum original range wins a bin; with
`rule="clearance"` clearance is computed for every beam first and the valid beam of minimum
clearance wins. A bin without a valid beam is *empty*: its point is a virtual return at
`range_max` along the bin's mean sensor bearing, `beam` is -1 and its velocity is zero (no motion
evidence). Its clearance is that of the virtual point under `rule="range"` and the sentinel
`range_max` [m] under `rule="clearance"` (no real clearance exceeds it when the sensor lies in
the footprint, since then δ <= r <= range_max). Under `rule="clearance"` equal clearances (all
returns inside the footprint have δ = 0) go to the shorter range; any remaining exact tie goes to
the lowest beam index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dclpp_dist.sim.geometry import Footprint, Rectangle, clearance_xy, rollout_clearance

PAPER_FOOTPRINT = Rectangle(0.30, 0.25)
"""The paper's 0.6 m x 0.5 m robot (§IV-A), a = 0.30 m, b = 0.25 m in eq. (4)."""

F1_STEP_S = 0.1
"""Δτ of the F1 rollout (§III-C) [s]."""
F1_STEPS = 8
"""K of the F1 rollout."""
F1_GATE_DISTANCE_M = 0.1
"""β_g of eq. (7) [m]."""
F1_GATE_TIME_S = 0.8
"""T_g of eq. (7) [s]."""
G2_STEP_S = 0.1
"""Δτ of the G2 rollout: K = 4 samples over a 0.4 s horizon [s]."""
G2_STEPS = 4
"""K of the G2 rollout."""
G2_DISTANCE_SCALE_M = 1.0
"""Normaliser of δ_min in eq. (8) [m]."""

# Float noise must not move τ* of eq. (7) off the earliest of several equal samples (e.g. a
# point sliding parallel to a rectangle face).
_TIE_TOLERANCE_M = 1e-9


@dataclass(frozen=True, slots=True)
class PooledScan:
    """One pooled scan: `n_bins` body-frame points and what features need of them."""

    points: np.ndarray
    """(n_bins, 2) selected points p of eq. (1), body frame [m]."""
    bearing: np.ndarray
    """(n_bins,) body-frame bearing ϑ [rad]; the sensor angle itself for a centred, aligned
    sensor, atan2(p_y, p_x) otherwise."""
    bearing_unit: np.ndarray
    """(n_bins, 2) [cos ϑ, sin ϑ]."""
    range: np.ndarray
    """(n_bins,) original sensor range r of the selected beam, `range_max` when empty [m]."""
    clearance: np.ndarray
    """(n_bins,) δ of eq. (3) [m] (empty bins: see the module docstring)."""
    beam: np.ndarray
    """(n_bins,) int index of the selected beam, -1 for an empty bin."""
    empty: np.ndarray
    """(n_bins,) bool, True where the bin had no valid beam."""
    direction: np.ndarray
    """(n_bins, 2) body-frame unit beam direction R_BL [cos θ, sin θ] (F1's radial axis)."""
    footprint: Footprint
    """The footprint B the clearances refer to (rollouts reuse it)."""
    n_beams: int
    """N, the number of beams of the scan that was pooled."""


def _mean_bin_angles(angles_binned: np.ndarray) -> np.ndarray:
    """Mean of each row of angles [rad], unwrapped about the row's first beam."""
    first = angles_binned[:, :1]
    offset = np.remainder(angles_binned - first + np.pi, 2.0 * np.pi) - np.pi
    return first[:, 0] + offset.sum(axis=1) / angles_binned.shape[1]


def pool_scan(
    ranges,
    angles,
    valid,
    n_bins: int = 90,
    range_max: float = 15.0,
    sensor_pose=(0.0, 0.0, 0.0),
    footprint: Footprint = PAPER_FOOTPRINT,
    rule: str = "range",
) -> PooledScan:
    """Pool N beams into `n_bins` points (§III-B, eqs. 1 and 3); see the module docstring.

    ranges [m], angles [rad] (sensor frame) and valid (bool) are each (N,), N a multiple of
    n_bins; `sensor_pose` = (x, y, yaw) of the sensor in the body frame [m, m, rad].
    """
    r = np.asarray(ranges, dtype=np.float64)
    theta = np.asarray(angles, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool)
    n_beams = r.shape[0] if r.ndim == 1 else -1
    if r.ndim != 1 or theta.shape != r.shape or ok.shape != r.shape:
        raise ValueError(
            f"ranges, angles and valid must all have shape (N,), got "
            f"{r.shape}, {theta.shape}, {ok.shape}"
        )
    if n_bins < 1 or n_beams % n_bins != 0 or n_beams == 0:
        raise ValueError(f"{n_beams} beams cannot be split into {n_bins} equal bins")
    if rule not in ("range", "clearance"):
        raise ValueError(f"unknown pooling rule {rule!r} (use 'range' or 'clearance')")
    per_bin = n_beams // n_bins
    tx, ty, yaw = (float(v) for v in sensor_pose)
    centred = tx == 0.0 and ty == 0.0
    aligned = yaw == 0.0
    ok = ok & np.isfinite(r)  # a NaN or inf range would otherwise win argmin or fake a point

    if rule == "range":
        key = np.where(ok, r, np.inf)
        beam = key.reshape(n_bins, per_bin).argmin(axis=1)
    else:
        body_theta = theta + yaw if not aligned else theta
        key = clearance_xy(r * np.cos(body_theta) + tx, r * np.sin(body_theta) + ty, footprint)
        key[~ok] = np.inf
        # Every return inside the footprint has δ = 0: break such ties by the shorter range,
        # not by beam order.
        binned = key.reshape(n_bins, per_bin)
        tied = binned == binned.min(axis=1, keepdims=True)
        beam = np.where(tied, r.reshape(n_bins, per_bin), np.inf).argmin(axis=1)
    beam += np.arange(0, n_beams, per_bin)
    empty = ~ok[beam]
    sel_range = r[beam]
    sel_theta = theta[beam]
    sel_key = key[beam]
    if empty.any():
        rows = np.flatnonzero(empty)
        sel_range[rows] = range_max
        sel_theta[rows] = _mean_bin_angles(theta.reshape(n_bins, per_bin)[rows])
        beam[rows] = -1

    body_theta = sel_theta + yaw if not aligned else sel_theta
    direction = np.empty((n_bins, 2))
    np.cos(body_theta, out=direction[:, 0])
    np.sin(body_theta, out=direction[:, 1])
    points = direction * sel_range[:, None]
    if not centred:
        points += (tx, ty)
    if centred and aligned:
        bearing, bearing_unit = sel_theta, direction
    else:
        bearing = np.arctan2(points[:, 1], points[:, 0])
        bearing_unit = np.stack((np.cos(bearing), np.sin(bearing)), axis=1)

    if rule == "range":
        clr = clearance_xy(points[:, 0], points[:, 1], footprint)
    else:
        clr = sel_key
        clr[empty] = range_max
    return PooledScan(
        points=points,
        bearing=bearing,
        bearing_unit=bearing_unit,
        range=sel_range,
        clearance=clr,
        beam=beam,
        empty=empty,
        direction=direction,
        footprint=footprint,
        n_beams=n_beams,
    )


def _select(per_beam, pooled: PooledScan, trailing: tuple, name: str) -> np.ndarray:
    """Per-beam values (N, *trailing) at the selected beams; zero for empty bins."""
    values = np.asarray(per_beam, dtype=np.float64)
    if values.shape != (pooled.n_beams, *trailing):
        raise ValueError(
            f"{name} must have shape {(pooled.n_beams, *trailing)}, got {values.shape}"
        )
    selected = values[pooled.beam]  # beam -1 reads the last beam; zeroed just below
    selected[pooled.empty] = 0.0
    return selected


def e3_features(pooled: PooledScan) -> np.ndarray:
    """E3 point features [cos ϑ, sin ϑ, r] (range, no motion), (n_bins, 3) float32."""
    out = np.empty((len(pooled.range), 3), dtype=np.float32)
    out[:, :2] = pooled.bearing_unit
    out[:, 2] = pooled.range
    return out


def b0_features(pooled: PooledScan) -> np.ndarray:
    """B0 point features [cos ϑ, sin ϑ, δ] of eq. (5) before φ_α, (n_bins, 3) float32."""
    out = np.empty((len(pooled.range), 3), dtype=np.float32)
    out[:, :2] = pooled.bearing_unit
    out[:, 2] = pooled.clearance
    return out


def b0_prec_features(pooled: PooledScan) -> np.ndarray:
    """B0-Prec point features: B0's [cos ϑ, sin ϑ, δ]; only the learnable map (eq. 9) differs."""
    return b0_features(pooled)


def f1_features(pooled: PooledScan, radial_velocity) -> np.ndarray:
    """F1 point features [cos ϑ, sin ϑ, δ, g], (n_bins, 4) float32 (eqs. 6-7).

    `radial_velocity` (N,) is ṙ per beam [m/s], positive when receding (IR-SIM's FMCW
    convention). The rollout uses the radial approximation ũ = ṙ R_BL [cos θ, sin θ].
    """
    r_dot = _select(radial_velocity, pooled, (), "radial_velocity")
    u = pooled.direction * r_dot[:, None]
    future = rollout_clearance(pooled.points, u, pooled.footprint, F1_STEP_S, F1_STEPS)
    d_min = future.min(axis=1)
    k_star = np.argmax(future <= (d_min + _TIE_TOLERANCE_M)[:, None], axis=1)
    tau_star_s = (k_star + 1) * F1_STEP_S
    gate = F1_GATE_DISTANCE_M / (d_min + F1_GATE_DISTANCE_M) * np.exp(-tau_star_s / F1_GATE_TIME_S)
    out = np.empty((len(d_min), 4), dtype=np.float32)
    out[:, :2] = pooled.bearing_unit
    out[:, 2] = pooled.clearance
    out[:, 3] = gate
    return out


def g2_features(pooled: PooledScan, relative_velocity_body) -> np.ndarray:
    """G2 point features [cos ϑ, sin ϑ, δ, c, 1 - δ̄_min, c (1 - t̄_e)], (n_bins, 6) float32 (eq. 8).

    `relative_velocity_body` (N, 2) is the oracle u = R_WB^T (v_obj - v_robot) per beam [m/s].
    Without entry (no zero-clearance sample) c = 0 and t_e = the 0.4 s horizon.
    """
    u = _select(relative_velocity_body, pooled, (2,), "relative_velocity_body")
    future = rollout_clearance(pooled.points, u, pooled.footprint, G2_STEP_S, G2_STEPS)
    entered = future <= 0.0
    c = entered.any(axis=1)
    horizon_s = G2_STEPS * G2_STEP_S
    t_entry_s = np.where(c, (np.argmax(entered, axis=1) + 1) * G2_STEP_S, horizon_s)
    # Both ratios are >= 0 by construction, so the clip of eq. (8) only needs its upper side.
    d_min_bar = np.minimum(future.min(axis=1) / G2_DISTANCE_SCALE_M, 1.0)
    t_entry_bar = np.minimum(t_entry_s / horizon_s, 1.0)
    out = np.empty((len(c), 6), dtype=np.float32)
    out[:, :2] = pooled.bearing_unit
    out[:, 2] = pooled.clearance
    out[:, 3] = c
    out[:, 4] = 1.0 - d_min_bar
    out[:, 5] = c * (1.0 - t_entry_bar)
    return out


def observe(
    variant: str,
    ranges,
    angles,
    valid,
    radial_velocity=None,
    relative_velocity_body=None,
    *,
    n_bins: int = 90,
    range_max: float = 15.0,
    sensor_pose=(0.0, 0.0, 0.0),
    footprint: Footprint = PAPER_FOOTPRINT,
    rule: str = "range",
) -> np.ndarray:
    """One scan -> the (n_bins, C) float32 raw point features of `variant` (e3/b0/b0_prec/f1/g2)."""
    if variant not in ("e3", "b0", "b0_prec", "f1", "g2"):
        raise ValueError(f"unknown variant {variant!r} (use e3, b0, b0_prec, f1 or g2)")
    if variant == "f1" and radial_velocity is None:
        raise ValueError("variant f1 needs radial_velocity (N,)")
    if variant == "g2" and relative_velocity_body is None:
        raise ValueError("variant g2 needs relative_velocity_body (N, 2)")
    pooled = pool_scan(
        ranges,
        angles,
        valid,
        n_bins=n_bins,
        range_max=range_max,
        sensor_pose=sensor_pose,
        footprint=footprint,
        rule=rule,
    )
    if variant == "e3":
        return e3_features(pooled)
    if variant == "f1":
        return f1_features(pooled, radial_velocity)
    if variant == "g2":
        return g2_features(pooled, relative_velocity_body)
    return b0_features(pooled)


def empty_scan(
    variant: str,
    angles,
    *,
    n_bins: int = 90,
    range_max: float = 15.0,
    sensor_pose=(0.0, 0.0, 0.0),
    footprint: Footprint = PAPER_FOOTPRINT,
    rule: str = "range",
) -> np.ndarray:
    """The (n_bins, C) features of a scan with no valid beam: every bin empty (nothing in range).

    What `observe` returns when no obstacle lies within `range_max`: each bin's virtual point at
    `range_max` along its mean bearing, its clearance (see the module docstring), zero motion.
    """
    n = np.asarray(angles).shape[0]
    zeros = np.zeros(n)
    return observe(
        variant,
        np.full(n, range_max),
        angles,
        np.zeros(n, dtype=bool),
        zeros,
        np.zeros((n, 2)),
        n_bins=n_bins,
        range_max=range_max,
        sensor_pose=sensor_pose,
        footprint=footprint,
        rule=rule,
    )


__all__ = [
    "PAPER_FOOTPRINT",
    "PooledScan",
    "b0_features",
    "b0_prec_features",
    "e3_features",
    "empty_scan",
    "f1_features",
    "g2_features",
    "observe",
    "pool_scan",
]
