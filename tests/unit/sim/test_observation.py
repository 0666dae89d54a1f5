"""observation: pooling rules, empty-bin fallback, E3/B0/F1/G2 features (eqs. 6-8), bench CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dclpp_dist.config import VARIANT_CHANNELS, VARIANTS
from dclpp_dist.sim.geometry import Circle, Rectangle, clearance, scan_to_points
from dclpp_dist.sim.observation import (
    PAPER_FOOTPRINT,
    b0_features,
    b0_prec_features,
    e3_features,
    empty_scan,
    f1_features,
    g2_features,
    observe,
    pool_scan,
)

N_BEAMS = 540
HALF_SPAN = math.pi * (N_BEAMS - 1) / N_BEAMS
ANGLES = np.linspace(-HALF_SPAN, HALF_SPAN, N_BEAMS)  # IR-SIM's 540-beam layout


def random_scan(seed, invalid_fraction=0.1):
    rng = np.random.default_rng(seed)
    ranges = rng.uniform(0.2, 15.0, N_BEAMS)
    valid = rng.random(N_BEAMS) > invalid_fraction
    valid[60:72] = False  # bins 10 and 11 empty
    radial = rng.normal(0.0, 1.0, N_BEAMS)
    relative = rng.normal(0.0, 1.0, (N_BEAMS, 2))
    return ranges, valid, radial, relative


def single_beam_scan(points):
    """One beam per bin hitting each body-frame point (centred sensor)."""
    pts = np.asarray(points, dtype=float)
    return np.hypot(pts[:, 0], pts[:, 1]), np.arctan2(pts[:, 1], pts[:, 0]), np.ones(len(pts), bool)


# ---- pooling -----------------------------------------------------------------------------


def test_min_range_valid_beam_wins_each_bin():
    angles = np.linspace(-0.3, 0.8, 12)
    ranges = np.array([5, 4, 3, 6, 2, 7, 8, 9, 1, 1.5, 0.9, 3.0])
    valid = np.ones(12, bool)
    valid[10] = False  # the shortest return of bin 2 is invalid and must not win
    p = pool_scan(ranges, angles, valid, n_bins=3)
    assert p.beam.tolist() == [2, 4, 8]
    assert p.range.tolist() == [3.0, 2.0, 1.0]
    assert not p.empty.any()
    assert np.array_equal(p.bearing, angles[[2, 4, 8]])
    assert np.allclose(p.points, scan_to_points(ranges[[2, 4, 8]], angles[[2, 4, 8]]))
    assert np.allclose(p.clearance, clearance(p.points, PAPER_FOOTPRINT))
    assert np.allclose(p.bearing_unit, np.column_stack([np.cos(p.bearing), np.sin(p.bearing)]))


@pytest.mark.parametrize("rule", ["range", "clearance"])
def test_non_finite_range_never_wins(rule):
    ranges = np.array([np.nan, 2.0, 3.0, np.inf, np.nan, np.nan])
    p = pool_scan(ranges, np.linspace(0, 1, 6), np.ones(6, bool), n_bins=2, rule=rule)
    assert p.beam[0] == 1
    assert p.empty.tolist() == [False, True] and np.isfinite(p.clearance).all()


def test_empty_bin_gets_mean_bearing_and_virtual_max_range_point():
    ranges, valid, _, _ = random_scan(3)
    for rule in ("range", "clearance"):
        p = pool_scan(ranges, ANGLES, valid, rule=rule)
        assert p.empty.tolist() == [i in (10, 11) for i in range(90)]
        assert p.beam[10] == -1 and p.beam[11] == -1 and (p.beam[~p.empty] >= 0).all()
        assert p.bearing[10] == pytest.approx(ANGLES[60:66].mean())
        assert p.range[11] == 15.0
        assert np.allclose(
            p.points[10], 15.0 * np.array([np.cos(p.bearing[10]), np.sin(p.bearing[10])])
        )
    ranged = pool_scan(ranges, ANGLES, valid, rule="range")
    assert ranged.clearance[10] == pytest.approx(clearance(ranged.points[10], PAPER_FOOTPRINT))
    sentinel = pool_scan(ranges, ANGLES, valid, rule="clearance")
    assert sentinel.clearance[10] == 15.0 and sentinel.clearance[11] == 15.0


def test_empty_bin_mean_bearing_across_the_pi_seam():
    angles = np.array([3.1, -3.1, 0.0, 0.1])
    p = pool_scan(
        np.ones(4), angles, np.array([False, False, True, True]), n_bins=2, range_max=10.0
    )
    assert abs(abs(p.bearing[0]) - math.pi) < 1e-9  # not the arithmetic mean 0
    assert np.allclose(p.points[0], [-10.0, 0.0], atol=1e-8)


def test_range_and_clearance_rules_differ():
    # Beam at 0° with r = 0.55 hits the front face (δ = 0.25); the corner beam near 40° with
    # the longer r = 0.6 is closer to the body corner (δ = hypot(0.16, 0.136) ≈ 0.21).
    angles = np.deg2rad([0.0, 13.0, 26.0, 40.0])
    ranges = np.array([0.55, 10.0, 10.0, 0.6])
    valid = np.ones(4, bool)
    by_range = pool_scan(ranges, angles, valid, n_bins=1, rule="range")
    by_clearance = pool_scan(ranges, angles, valid, n_bins=1, rule="clearance")
    assert by_range.beam.tolist() == [0] and by_clearance.beam.tolist() == [3]
    assert by_range.clearance[0] == pytest.approx(0.25)
    corner = 0.6 * np.array([math.cos(angles[3]), math.sin(angles[3])])
    assert by_clearance.clearance[0] == pytest.approx(math.hypot(corner[0] - 0.3, corner[1] - 0.25))
    assert by_clearance.clearance[0] < by_range.clearance[0]


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rule=st.sampled_from(["range", "clearance"]))
def test_pooling_invariant_to_beam_order_within_bins(seed, rule):
    ranges, valid, radial, relative = random_scan(seed)
    rng = np.random.default_rng(seed + 1)
    perm = (
        np.arange(0, N_BEAMS, 6)[:, None] + rng.permuted(np.tile(np.arange(6), (90, 1)), axis=1)
    ).ravel()
    a = pool_scan(ranges, ANGLES, valid, rule=rule)
    b = pool_scan(ranges[perm], ANGLES[perm], valid[perm], rule=rule)
    assert np.array_equal(a.points[~a.empty], b.points[~b.empty])
    for field in ("range", "clearance", "empty"):
        assert np.array_equal(getattr(a, field), getattr(b, field))
    assert np.array_equal(perm[b.beam[~b.empty]], a.beam[~a.empty])
    for variant in ("f1", "g2"):
        fa = observe(variant, ranges, ANGLES, valid, radial, relative, rule=rule)
        fb = observe(
            variant,
            ranges[perm],
            ANGLES[perm],
            valid[perm],
            radial[perm],
            relative[perm],
            rule=rule,
        )
        assert np.allclose(fa, fb, atol=1e-6)  # empty bins' mean bearing may differ by ulps


def test_offset_sensor_uses_eq1_and_body_bearing():
    ranges, valid, _, _ = random_scan(5)
    pose = (0.25, -0.1, 0.4)
    p = pool_scan(ranges, ANGLES, valid, sensor_pose=pose)
    sel = p.beam[~p.empty]
    assert np.allclose(p.points[~p.empty], scan_to_points(ranges[sel], ANGLES[sel], pose))
    assert np.allclose(p.bearing, np.arctan2(p.points[:, 1], p.points[:, 0]))
    sensor_dir = np.column_stack([np.cos(ANGLES[sel] + 0.4), np.sin(ANGLES[sel] + 0.4)])
    assert np.allclose(p.direction[~p.empty], sensor_dir)
    assert not np.allclose(p.bearing[~p.empty], ANGLES[sel] + 0.4)  # the offset moves ϑ
    assert np.allclose(p.points - np.array(pose[:2]), p.direction * p.range[:, None])
    assert np.allclose(p.clearance, clearance(p.points, PAPER_FOOTPRINT))


def test_pooling_rejects_bad_input():
    r, v = np.ones(10), np.ones(10, bool)
    with pytest.raises(ValueError):
        pool_scan(r, np.zeros(10), v, n_bins=3)
    with pytest.raises(ValueError):
        pool_scan(r, np.zeros(10), v, n_bins=5, rule="nearest")
    with pytest.raises(ValueError):
        pool_scan(r, np.zeros(9), v, n_bins=5)


def test_other_footprints_pass_through():
    ranges, valid, _, _ = random_scan(7)
    p = pool_scan(ranges, ANGLES, valid, footprint=Circle(0.4))
    assert np.allclose(p.clearance, np.maximum(p.range - 0.4, 0.0))


# ---- features ----------------------------------------------------------------------------


def test_e3_and_b0_channels():
    ranges, valid, _, _ = random_scan(11)
    p = pool_scan(ranges, ANGLES, valid)
    e3, b0 = e3_features(p), b0_features(p)
    assert e3.dtype == np.float32 and e3.shape == (90, 3)
    assert np.allclose(e3[:, 0], np.cos(p.bearing)) and np.allclose(e3[:, 1], np.sin(p.bearing))
    assert np.allclose(e3[:, 2], p.range)
    assert np.allclose(b0[:, 2], p.clearance) and not np.allclose(b0[:, 2], e3[:, 2])
    assert np.array_equal(b0_prec_features(p), b0)


def test_f1_hand_cases():
    # approach reaching the front face at k=6; approach touching it at k=5 (then inside);
    # receding along +y; static behind.
    ranges = np.array([0.85, 0.8, 1.25, 2.3])
    angles = np.array([0.0, 0.0, math.pi / 2, math.pi])
    r_dot = np.array([-1.0, -1.0, 2.0, 0.0])
    p = pool_scan(ranges, angles, np.ones(4, bool), n_bins=4)
    f = f1_features(p, r_dot)
    assert f.shape == (4, 4) and f.dtype == np.float32
    assert np.allclose(f[:, 2], [0.55, 0.5, 1.0, 2.0])
    assert f[0, 3] == pytest.approx(math.exp(-0.6 / 0.8), rel=1e-6)  # δ_min 0 at τ* = 0.6
    assert f[1, 3] == pytest.approx(math.exp(-0.5 / 0.8), rel=1e-6)  # earliest of the zeros
    assert f[2, 3] == pytest.approx(0.1 / 1.3 * math.exp(-0.1 / 0.8), rel=1e-6)  # τ* = Δτ
    assert f[3, 3] == pytest.approx(0.1 / 2.1 * math.exp(-0.1 / 0.8), rel=1e-6)


def test_f1_radial_approximation_ignores_tangential_crossing():
    # A point crossing in front has ṙ = 0: F1 sees it as static, unlike the oracle G2.
    ranges, angles, valid = single_beam_scan([[0.1, 0.9]])
    p = pool_scan(ranges, angles, valid, n_bins=1)
    g = f1_features(p, np.zeros(1))[0, 3]
    assert g == pytest.approx(0.1 / (0.65 + 0.1) * math.exp(-0.1 / 0.8), rel=1e-6)
    oracle = g2_features(p, np.array([[0.0, -3.0]]))[0]
    assert oracle[3] == 1.0


def test_g2_hand_cases():
    pts = [[0.75, 0.0], [0.75, 0.0], [0.1, 0.9], [0.5, 1.0], [0.65, 0.0], [3.0, 0.0]]
    u = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -3.0], [0.0, -3.0], [-1.0, 0.0], [0.0, 0.0]])
    ranges, angles, valid = single_beam_scan(pts)
    p = pool_scan(ranges, angles, valid, n_bins=len(pts))
    f = g2_features(p, u)
    assert f.shape == (6, 6) and f.dtype == np.float32
    expected = np.array(
        [
            [0.0, 1 - 0.05, 0.0],  # approaching, stops short: δ_min = 0.05, no entry
            [0.0, 1 - 0.55, 0.0],  # receding: δ_min at k = 1
            [1.0, 1.0, 0.25],  # crossing into the body: entry at t_e = 0.3 s
            [0.0, 1 - 0.2, 0.0],  # crossing in front at 0.2 m: no entry
            [1.0, 1.0, 0.0],  # entry only at the last sample: c (1 - 1) = 0
            [0.0, 0.0, 0.0],  # static, 2.7 m away: δ̄_min clipped to 1
        ]
    )
    assert np.allclose(f[:, 3:], expected, atol=1e-6)
    assert np.allclose(f[:, 2], clearance(p.points, PAPER_FOOTPRINT))


def test_empty_bins_get_zero_velocity():
    angles = np.linspace(-math.pi, math.pi, 8, endpoint=False)
    ranges = np.full(8, 1.0)
    valid = np.array([True, True, False, False, True, True, True, True])
    radial = np.full(8, -5.0)  # every beam's point would be inside the body at τ = 0.2 s
    relative = radial[:, None] * np.column_stack([np.cos(angles), np.sin(angles)])
    p = pool_scan(ranges, angles, valid, n_bins=4, range_max=5.0)
    assert p.empty.tolist() == [False, True, False, False]
    f1 = f1_features(p, radial)
    still = f1_features(p, np.zeros(8))
    assert f1[1, 3] == pytest.approx(still[1, 3])
    d = p.clearance[1]
    assert f1[1, 3] == pytest.approx(0.1 / (d + 0.1) * math.exp(-0.1 / 0.8), rel=1e-6)
    assert f1[0, 3] > 0.5  # a valid beam's velocity is used
    g2 = g2_features(p, relative)
    assert g2[1, 3:].tolist() == [0.0, 0.0, 0.0]  # no entry, δ̄_min = 1, no t_e
    assert g2[0, 3] == 1.0


def test_empty_scan_is_every_bin_empty_at_range_max_with_no_motion():
    bearing = np.arange(90) * (2 * math.pi / 90) + ANGLES[0] + 2.5 * (ANGLES[1] - ANGLES[0])
    unit = np.column_stack([np.cos(bearing), np.sin(bearing)])
    unit = np.where(np.abs(unit) < 1e-12, 0.0, unit)
    for variant in VARIANTS:
        f = empty_scan(variant, ANGLES, range_max=15.0)
        assert f.shape == (90, VARIANT_CHANNELS[variant]) and f.dtype == np.float32
        assert np.allclose(f[:, :2], unit, atol=1e-6)  # each bin's mean bearing
        far = clearance(15.0 * unit, PAPER_FOOTPRINT)  # 14.7-14.75 m
        assert np.allclose(f[:, 2], 15.0 if variant == "e3" else far, atol=1e-5)
    gate = 0.1 / (far + 0.1) * math.exp(-0.1 / 0.8)  # eq. (7) of a still point, tiny
    assert np.allclose(empty_scan("f1", ANGLES)[:, 3], gate, rtol=1e-5)
    assert not empty_scan("g2", ANGLES)[:, 3:].any()  # no entry, δ̄_min clipped to 1
    assert np.allclose(empty_scan("b0", ANGLES, rule="clearance")[:, 2], 15.0)
    # The same as a scan whose beams all returned nothing, whatever their ranges and velocities.
    ranges, _, radial, relative = random_scan(3)
    none = np.zeros(N_BEAMS, dtype=bool)
    for variant in VARIANTS:
        assert np.array_equal(
            empty_scan(variant, ANGLES, range_max=9.0, n_bins=30),
            observe(variant, ranges, ANGLES, none, radial, relative, range_max=9.0, n_bins=30),
        )


# ---- observe -----------------------------------------------------------------------------


def test_observe_shapes_match_config_and_feature_functions():
    ranges, valid, radial, relative = random_scan(13)
    p = pool_scan(ranges, ANGLES, valid)
    direct = {
        "e3": e3_features(p),
        "b0": b0_features(p),
        "b0_prec": b0_prec_features(p),
        "f1": f1_features(p, radial),
        "g2": g2_features(p, relative),
    }
    assert set(direct) == set(VARIANTS)
    for variant in VARIANTS:
        obs = observe(variant, ranges, ANGLES, valid, radial, relative)
        assert obs.shape == (90, VARIANT_CHANNELS[variant]) and obs.dtype == np.float32
        assert np.array_equal(obs, direct[variant])
        assert np.isfinite(obs).all()


def test_observe_rejects_unknown_variant_and_missing_velocity():
    ranges, valid, radial, relative = random_scan(17)
    with pytest.raises(ValueError):
        observe("b1", ranges, ANGLES, valid, radial, relative)
    with pytest.raises(ValueError):
        observe("f1", ranges, ANGLES, valid, relative_velocity_body=relative)
    with pytest.raises(ValueError):
        observe("g2", ranges, ANGLES, valid, radial_velocity=radial)
    with pytest.raises(ValueError):
        observe("g2", ranges, ANGLES, valid, relative_velocity_body=radial)  # wrong shape
    assert observe("b0", ranges, ANGLES, valid).shape == (90, 3)  # needs no velocity


def test_observe_footprint_changes_only_clearance_channels():
    ranges, valid, _, _ = random_scan(19)
    small = observe("b0", ranges, ANGLES, valid, footprint=Rectangle(0.1, 0.1))
    big = observe("b0", ranges, ANGLES, valid)
    assert np.array_equal(small[:, :2], big[:, :2])
    assert (small[:, 2] >= big[:, 2]).all() and (small[:, 2] > big[:, 2]).any()


def test_bench_obs_cli_prints_json_last():
    r = subprocess.run(
        [sys.executable, "-m", "dclpp_dist", "bench", "obs", "--scans", "50"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout.strip().splitlines()[-1])
    assert set(result["us_per_scan"]) == set(VARIANTS)
    assert all(v > 0 for v in result["us_per_scan"].values())
    assert result["scans"] == 50 and result["beams"] == 540
