"""Body-frame geometry: scan points (eq. 1), footprint clearance (eqs. 3-4), linear rollouts (eq. 6).

Pure numpy. Every point is in the robot body frame [m]; a footprint is the closed, *filled*
region B, and `clearance` is the unsigned distance dist(p, B) of eq. (3): zero on and inside B.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Rectangle:
    """Centred, axis-aligned rectangle B = [-a, a] x [-b, b] of eq. (4)."""

    half_length: float
    """a: half extent along body x [m]."""
    half_width: float
    """b: half extent along body y [m]."""

    def __post_init__(self) -> None:
        if not (self.half_length > 0 and self.half_width > 0):
            raise ValueError(f"Rectangle half extents must be > 0, got {self!r}")


@dataclass(frozen=True)
class Circle:
    """Centred disc of radius R."""

    radius: float
    """R [m]."""

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ValueError(f"Circle radius must be > 0, got {self.radius!r}")


class Polygon:
    """Simple polygon (convex or not), vertices (M, 2) in the body frame [m], CCW or CW."""

    __slots__ = ("vertices", "_start", "_edge", "_inv_len2", "_inv_slope")

    def __init__(self, vertices) -> None:
        v = np.array(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2:
            raise ValueError(f"Polygon vertices must have shape (M, 2), got {v.shape}")
        if len(v) > 1 and np.array_equal(v[0], v[-1]):
            v = v[:-1]  # an explicitly closed ring would add a zero-length edge
        if len(v) < 3 or not np.all(np.isfinite(v)):
            raise ValueError("Polygon needs at least 3 finite vertices")
        v.setflags(write=False)
        self.vertices = v
        end = np.roll(v, -1, axis=0)
        edge = end - v
        len2 = np.einsum("ij,ij->i", edge, edge)
        # Repeated vertices give zero-length edges: their projection parameter is pinned to 0.
        self._start = v
        self._edge = edge
        self._inv_len2 = np.divide(1.0, len2, out=np.zeros_like(len2), where=len2 > 0)
        # dx/dy of each edge, used only for edges that straddle a point's y (so dy != 0 there).
        dy = edge[:, 1]
        self._inv_slope = np.divide(edge[:, 0], dy, out=np.zeros_like(dy), where=dy != 0)

    def __repr__(self) -> str:
        return f"Polygon({self.vertices.tolist()!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Polygon) and np.array_equal(self.vertices, other.vertices)

    def __hash__(self) -> int:
        return hash(self.vertices.tobytes())


Footprint = Rectangle | Circle | Polygon


def _rectangle_clearance(x: np.ndarray, y: np.ndarray, a: float, b: float) -> np.ndarray:
    """Eq. (4) on separate coordinate arrays (any equal shapes)."""
    dx = np.abs(x)
    dx -= a
    np.maximum(dx, 0.0, out=dx)
    dy = np.abs(y)
    dy -= b
    np.maximum(dy, 0.0, out=dy)
    # In-place sqrt(dx² + dy²): np.hypot is about twice as slow on these small arrays.
    dx *= dx
    dy *= dy
    dx += dy
    return np.sqrt(dx, out=dx)


def _circle_clearance(x: np.ndarray, y: np.ndarray, radius: float) -> np.ndarray:
    d = x * x
    d += y * y
    np.sqrt(d, out=d)
    d -= radius
    return np.maximum(d, 0.0, out=d)


def _polygon_clearance(x: np.ndarray, y: np.ndarray, poly: Polygon) -> np.ndarray:
    """Distance to the boundary segments for exterior points, 0 inside (even-odd rule)."""
    px = x[..., None] - poly._start[:, 0]
    py = y[..., None] - poly._start[:, 1]
    ex, ey = poly._edge[:, 0], poly._edge[:, 1]
    t = (px * ex + py * ey) * poly._inv_len2
    np.clip(t, 0.0, 1.0, out=t)
    rx = px - t * ex
    ry = py - t * ey
    dist = np.sqrt(np.min(rx * rx + ry * ry, axis=-1))
    # Even-odd crossing test of a ray towards +x. Boundary points may land either side of it,
    # but their segment distance is 0 anyway, so the result is 0 there regardless.
    start_above = py < 0.0  # point y above the edge start  <=>  start y below point y
    end_above = py < ey
    straddle = start_above != end_above
    crosses = straddle & (px < py * poly._inv_slope)
    inside = (np.count_nonzero(crosses, axis=-1) & 1).astype(bool)
    dist[inside] = 0.0
    return dist


def clearance_xy(x: np.ndarray, y: np.ndarray, footprint: Footprint) -> np.ndarray:
    """dist((x, y), B) of eq. (3) for coordinate arrays of one shape [m]; same shape out."""
    if np.ndim(x) == 0:  # the in-place kernels need arrays, not numpy scalars
        return clearance_xy(np.reshape(x, 1), np.reshape(y, 1), footprint).reshape(())
    if isinstance(footprint, Rectangle):
        return _rectangle_clearance(x, y, footprint.half_length, footprint.half_width)
    if isinstance(footprint, Circle):
        return _circle_clearance(x, y, footprint.radius)
    if isinstance(footprint, Polygon):
        return _polygon_clearance(x, y, footprint)
    raise TypeError(f"unknown footprint type {type(footprint).__name__}")


def clearance(points, footprint: Footprint) -> np.ndarray:
    """Unsigned distance dist(p, B) of eq. (3)-(4); points (..., 2) body frame [m] -> (...,) [m]."""
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1:] != (2,):
        raise ValueError(f"points must have shape (..., 2), got {p.shape}")
    return clearance_xy(p[..., 0], p[..., 1], footprint)


def scan_to_points(ranges, angles, sensor_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Eq. (1): p = R_BL r [cos θ, sin θ] + t_BL; ranges, angles (N,) sensor frame -> (N, 2) body [m].

    `sensor_pose` = (x, y, yaw) of the sensor in the body frame [m, m, rad].
    """
    r = np.asarray(ranges, dtype=np.float64)
    theta = np.asarray(angles, dtype=np.float64)
    tx, ty, yaw = (float(v) for v in sensor_pose)
    body_angle = theta + yaw if yaw != 0.0 else theta
    out = np.empty(np.broadcast_shapes(r.shape, theta.shape) + (2,))
    np.multiply(r, np.cos(body_angle), out=out[..., 0])
    np.multiply(r, np.sin(body_angle), out=out[..., 1])
    if tx != 0.0 or ty != 0.0:
        out += (tx, ty)
    return out


def rollout_clearance(
    points, velocity, footprint: Footprint, step_s: float, n_steps: int
) -> np.ndarray:
    """Eq. (6): δ(τ_k) = dist(p + u τ_k, B) for τ_k = k·step_s, k = 1..n_steps.

    points, velocity (..., 2) body frame [m], [m/s] -> (..., n_steps) [m]. Fixed orientation:
    the rotation term of eq. (5) is deliberately left out, as in the paper.
    """
    p = np.asarray(points, dtype=np.float64)
    u = np.asarray(velocity, dtype=np.float64)
    tau_s = step_s * np.arange(1, n_steps + 1, dtype=np.float64)
    x = p[..., 0, None] + u[..., 0, None] * tau_s
    y = p[..., 1, None] + u[..., 1, None] * tau_s
    return clearance_xy(x, y, footprint)


__all__ = [
    "Circle",
    "Footprint",
    "Polygon",
    "Rectangle",
    "clearance",
    "clearance_xy",
    "rollout_clearance",
    "scan_to_points",
]
