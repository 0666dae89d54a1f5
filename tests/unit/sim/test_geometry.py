"""geometry: hand-computed clearances (eq. 4), eq. (1) transforms, eq. (6) rollouts, shapely checks."""

import math

import numpy as np
import pytest
import shapely.geometry as sg
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dclpp_dist.sim.geometry import (
    Circle,
    Polygon,
    Rectangle,
    clearance,
    rollout_clearance,
    scan_to_points,
)

ROBOT = Rectangle(0.30, 0.25)
L_SHAPE = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]  # non-convex, CCW


@pytest.mark.parametrize(
    "point, expected",
    [
        ((1.0, 0.0), 0.7),  # front face
        ((0.0, -0.5), 0.25),  # side face
        ((-0.9, 0.1), 0.6),  # rear face, off-axis: still a face distance
        ((0.6, 0.65), 0.5),  # corner region: sqrt(0.3² + 0.4²)
        ((-0.6, -0.65), 0.5),  # opposite corner
        ((0.1, 0.1), 0.0),  # inside
        ((0.0, 0.0), 0.0),  # centre
        ((0.3, 0.1), 0.0),  # on a face
        ((0.3, -0.25), 0.0),  # on a corner
    ],
)
def test_rectangle_hand_cases(point, expected):
    assert clearance(np.array(point), ROBOT) == pytest.approx(expected, abs=1e-12)


def test_rectangle_is_not_range_minus_radius():
    # The closest footprint point lies on a side, away from the ray (Fig. 1a).
    p = np.array([0.5, 0.5])
    assert clearance(p, ROBOT) == pytest.approx(math.hypot(0.2, 0.25))
    assert clearance(p, ROBOT) != pytest.approx(np.linalg.norm(p) - math.hypot(0.3, 0.25))


@pytest.mark.parametrize(
    "point, expected",
    [
        ((3.0, 4.0), 4.5),
        ((0.1, 0.0), 0.0),
        ((0.0, -0.5), 0.0),
        ((-0.3, 0.4), 0.0),
        ((0.0, 0.0), 0.0),
        ((-1.0, 0.0), 0.5),
    ],
)
def test_circle_hand_cases(point, expected):
    assert clearance(np.array(point), Circle(0.5)) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("vertices", [L_SHAPE, L_SHAPE[::-1]], ids=["ccw", "cw"])
@pytest.mark.parametrize(
    "point, expected",
    [
        ((1.5, 1.5), 0.5),  # in the notch: outside the filled L
        ((1.2, 1.1), 0.1),  # notch, nearer the lower notch edge
        ((3.0, 0.5), 1.0),  # beside the right face
        ((3.0, 3.0), math.hypot(2, 1)),  # nearest is vertex (1, 2)
        ((0.5, 1.5), 0.0),  # inside the upper arm
        ((1.5, 0.5), 0.0),  # inside the lower arm
        ((1.0, 1.5), 0.0),  # on an inner edge
        ((1.0, 1.0), 0.0),  # on the reflex vertex
        ((2.0, 0.0), 0.0),  # on a convex vertex
    ],
)
def test_non_convex_polygon_hand_cases(vertices, point, expected):
    assert clearance(np.array(point), Polygon(vertices)) == pytest.approx(expected, abs=1e-12)


def test_clearance_keeps_leading_shape():
    pts = np.random.default_rng(0).uniform(-2, 2, (3, 4, 2))
    for fp in (ROBOT, Circle(0.4), Polygon(L_SHAPE)):
        d = clearance(pts, fp)
        assert d.shape == (3, 4)
        assert np.allclose(d.reshape(-1), clearance(pts.reshape(-1, 2), fp))


def test_closed_ring_equals_open_ring():
    pts = np.random.default_rng(1).uniform(-1, 3, (50, 2))
    closed = Polygon(L_SHAPE + [L_SHAPE[0]])
    assert np.array_equal(clearance(pts, closed), clearance(pts, Polygon(L_SHAPE)))


def test_invalid_footprints_raise():
    with pytest.raises(ValueError):
        Rectangle(0.0, 0.2)
    with pytest.raises(ValueError):
        Circle(-1.0)
    with pytest.raises(ValueError):
        Polygon([(0, 0), (1, 0)])
    with pytest.raises(ValueError):
        Polygon(np.zeros((4, 3)))
    with pytest.raises(ValueError):
        clearance(np.zeros((5, 3)), ROBOT)


def test_scan_to_points_centred_and_offset():
    r = np.array([2.0, 1.0])
    th = np.array([math.pi / 2, 0.0])
    assert np.allclose(scan_to_points(r, th), [[0.0, 2.0], [1.0, 0.0]], atol=1e-12)
    # Sensor 0.2 m forward, 0.1 m right, turned 90° left: R_BL maps sensor x to body y.
    pose = (0.2, -0.1, math.pi / 2)
    p = scan_to_points(np.array([1.0, 1.0, 2.0]), np.array([0.0, math.pi / 2, math.pi]), pose)
    assert np.allclose(p, [[0.2, 0.9], [-0.8, -0.1], [0.2, -2.1]], atol=1e-12)


def test_scan_to_points_then_clearance_sees_the_offset():
    # Same range and sensor angle, but a sensor mounted on the front face: the point is closer.
    r, th = np.array([1.0]), np.array([0.0])
    assert clearance(scan_to_points(r, th), ROBOT)[0] == pytest.approx(0.7)
    assert clearance(scan_to_points(r, th, (0.3, 0.0, 0.0)), ROBOT)[0] == pytest.approx(1.0)
    assert clearance(scan_to_points(r, th, (0.0, 0.0, math.pi / 2)), ROBOT)[0] == pytest.approx(
        0.75
    )


def test_rollout_clearance_head_on():
    d = rollout_clearance(np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]]), ROBOT, 0.1, 8)
    assert d.shape == (1, 8)
    assert np.allclose(d[0], [0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.0, 0.0], atol=1e-12)


def test_rollout_clearance_crossing_and_static():
    pts = np.array([[0.5, 1.0], [0.0, 2.25]])
    vel = np.array([[0.0, -3.0], [0.0, 0.0]])
    d = rollout_clearance(pts, vel, ROBOT, 0.1, 4)
    expected_crossing = [math.hypot(0.2, 0.45), math.hypot(0.2, 0.15), 0.2, 0.2]
    assert np.allclose(d[0], expected_crossing, atol=1e-12)
    assert np.allclose(d[1], 2.0)


# ---- property tests against shapely -------------------------------------------------------


def shapely_distance(points, geom):
    return np.array([sg.Point(p).distance(geom) for p in points])


def random_points(seed, scale, n=40):
    return np.random.default_rng(seed).uniform(-scale, scale, (n, 2))


@settings(max_examples=40, deadline=None)
@given(a=st.floats(0.05, 2.0), b=st.floats(0.05, 2.0), seed=st.integers(0, 2**32 - 1))
def test_rectangle_matches_shapely(a, b, seed):
    pts = random_points(seed, 4.0)
    pts = np.vstack([pts, [[a, 0.0], [a, b], [0.0, -b]]])  # boundary points too
    expected = shapely_distance(pts, sg.box(-a, -b, a, b))
    assert np.allclose(clearance(pts, Rectangle(a, b)), expected, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(radius=st.floats(0.05, 2.0), seed=st.integers(0, 2**32 - 1))
def test_circle_matches_shapely_buffer(radius, seed):
    pts = random_points(seed, 4.0)
    disc = sg.Point(0.0, 0.0).buffer(radius, quad_segs=256)
    # The 1024-gon lies inside the circle by at most R (1 - cos(π/1024)) < 5e-6 R.
    assert np.allclose(
        clearance(pts, Circle(radius)), shapely_distance(pts, disc), atol=1e-5 * radius
    )


@st.composite
def star_polygons(draw):
    """Simple, usually non-convex polygons: sorted distinct angles, random radii, offset."""
    n = draw(st.integers(3, 12))
    angles = sorted(
        draw(
            st.lists(
                st.floats(0.0, 2 * math.pi, exclude_max=True), min_size=n, max_size=n, unique=True
            )
        )
    )
    assume(np.min(np.diff(angles + [angles[0] + 2 * math.pi])) > 0.05)
    radii = draw(st.lists(st.floats(0.1, 2.0), min_size=n, max_size=n))
    centre = draw(st.tuples(st.floats(-1, 1), st.floats(-1, 1)))
    verts = np.column_stack([np.cos(angles), np.sin(angles)]) * np.array(radii)[:, None]
    verts += centre
    if draw(st.booleans()):
        verts = verts[::-1]  # clockwise
    return verts


@settings(max_examples=60, deadline=None)
@given(verts=star_polygons(), seed=st.integers(0, 2**32 - 1))
def test_polygon_matches_shapely(verts, seed):
    geom = sg.Polygon(verts)
    assume(geom.is_valid and geom.area > 1e-3)
    edge_midpoints = 0.5 * (verts + np.roll(verts, -1, axis=0))
    pts = np.vstack([random_points(seed, 3.5), verts, edge_midpoints])
    assert np.allclose(clearance(pts, Polygon(verts)), shapely_distance(pts, geom), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(3, 20))
def test_convex_polygon_matches_shapely(seed, n):
    hull = sg.MultiPoint(np.random.default_rng(seed).uniform(-1.5, 1.5, (n, 2))).convex_hull
    assume(hull.geom_type == "Polygon" and hull.area > 1e-3)
    verts = np.asarray(hull.exterior.coords)
    pts = random_points(seed + 1, 3.0)
    assert np.allclose(clearance(pts, Polygon(verts)), shapely_distance(pts, hull), atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(a=st.floats(0.05, 2.0), b=st.floats(0.05, 2.0), seed=st.integers(0, 2**32 - 1))
def test_rectangle_polygon_fast_path_agree(a, b, seed):
    pts = random_points(seed, 3.0)
    corners = [(-a, -b), (a, -b), (a, b), (-a, b)]
    assert np.allclose(
        clearance(pts, Rectangle(a, b)), clearance(pts, Polygon(corners)), atol=1e-12
    )
