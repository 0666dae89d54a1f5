"""statistics.py: hand-computed cases of each formula."""

import math

import numpy as np
import pytest

from dclpp_dist.evaluation.statistics import (
    abs_diff_excess_bootstrap,
    last_k_mean,
    mcnemar_exact,
    paired_bootstrap,
    seed_summary,
    wilson_interval,
)


def test_wilson_interval_matches_the_closed_form_at_the_edges_and_inside():
    # k = 0: low 0, high z^2 / (n + z^2); k = n mirrors it.
    z2 = 1.959963984540054**2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + z2), 1.0))
    # 63 of 100 (E3 seed 1 at 200k): [0.5322, 0.7181] (Newcombe 1998, method 3).
    assert wilson_interval(63, 100) == pytest.approx((0.5322, 0.7181), abs=1e-4)
    with pytest.raises(ValueError):
        wilson_interval(5, 0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)


def test_mcnemar_exact_is_the_two_sided_binomial_tail_of_the_discordant_pairs():
    assert mcnemar_exact(0, 5) == pytest.approx(2 / 2**5)
    assert mcnemar_exact(1, 9) == pytest.approx(2 * 11 / 2**10)
    assert mcnemar_exact(3, 3) == 1.0 and mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(9, 1) == mcnemar_exact(1, 9)
    # Large counts stay finite (no 2^n overflow) and tiny.
    assert 0.0 <= mcnemar_exact(0, 1200) < 1e-300
    assert math.isfinite(mcnemar_exact(400, 600))


def test_seed_summary_gives_a_t_interval_from_three_seeds_and_a_range_below():
    two = seed_summary([0.0, 59.0])
    assert (two.mean, two.low, two.high) == (29.5, None, None)
    assert two.describe() == "29.5 (range 0.0–59.0)"
    assert seed_summary([42.0]).describe() == "42.0 (1 seed)"
    three = seed_summary([1.0, 2.0, 3.0])
    # sd 1, t(0.975, 2) = 4.302653: half width 4.302653 / sqrt(3) = 2.484138
    assert three.low == pytest.approx(2.0 - 2.484138, abs=1e-5)
    assert three.describe() == "2.0 [-0.5, 4.5]"


def test_paired_bootstrap_of_identical_and_opposite_arms():
    same = paired_bootstrap([([True, False] * 50, [True, False] * 50)], n_resamples=200)
    assert (same.mean_diff_points, same.low_points, same.high_points) == (0.0, 0.0, 0.0)
    best = paired_bootstrap([([True] * 30, [False] * 30)] * 2, n_resamples=200)
    assert (best.mean_diff_points, best.low_points, best.high_points) == (100.0, 100.0, 100.0)
    assert best.n_seeds == 2 and best.n_tasks == 60


def test_paired_bootstrap_interval_brackets_the_mean_and_is_reproducible():
    a = [i % 3 != 0 for i in range(100)]  # 66 solved
    b = [i % 2 == 0 for i in range(100)]  # 50 solved
    r1 = paired_bootstrap([(a, b)], n_resamples=2000, seed=1)
    r2 = paired_bootstrap([(a, b)], n_resamples=2000, seed=1)
    assert r1 == r2
    assert r1.mean_diff_points == pytest.approx(16.0)
    assert r1.low_points < 16.0 < r1.high_points
    # The standard error of a mean paired difference on 100 tasks here is ~6 points: the
    # interval is about +-12 wide, not +-1 nor +-50.
    assert 15 < r1.high_points - r1.low_points < 35
    with pytest.raises(ValueError):
        paired_bootstrap([([True], [True, False])])


def test_last_k_mean_uses_the_newest_checkpoints():
    curve = [(30, 30.0), (10, 10.0), (20, 20.0), (40, 40.0), (50, 50.0), (60, 60.0)]
    assert last_k_mean(curve, 5) == (40.0, 5)
    assert last_k_mean(curve[:2], 5) == (20.0, 2)


def test_abs_diff_excess_is_the_mean_abs_difference_less_the_reference_pairs_mean():
    # Two checkpoints, four tasks. A - B: +1 task of 4 at the first, -2 at the second, so the
    # mean |difference| is (25 + 50) / 2 = 37.5 points. Reference pairs: 25 and 0 points at both
    # checkpoints, 12.5 on average over the pairs, so E = 37.5 - 12.5.
    a = np.array([[1, 1, 0, 0], [1, 0, 0, 0]])
    b = np.array([[1, 0, 0, 0], [1, 1, 1, 0]])
    x = np.array([[1, 1, 0, 0], [1, 1, 0, 0]])
    y = np.array([[1, 0, 0, 0], [1, 0, 0, 0]])
    got = abs_diff_excess_bootstrap((a, b), [(x, y), (x, x)], n_resamples=2_000)
    assert got.excess_points == pytest.approx(25.0)
    assert (got.n_checkpoints, got.n_tasks) == (2, 4)
    assert got.low_points < got.high_points
    assert got == abs_diff_excess_bootstrap((a, b), [(x, y), (x, x)], n_resamples=2_000)


def test_abs_diff_excess_draws_the_same_tasks_for_every_run_and_checkpoint():
    # When the pair under test is the reference pair itself, the excess is 0 in every resample
    # only if one task draw serves both; independent draws would spread it around 0.
    rng = np.random.default_rng(1)
    a, b = rng.integers(0, 2, (5, 50)), rng.integers(0, 2, (5, 50))
    got = abs_diff_excess_bootstrap((a, b), [(a, b)], n_resamples=500)
    assert (got.excess_points, got.low_points, got.high_points) == (0.0, 0.0, 0.0)


def test_abs_diff_excess_refuses_mismatched_or_missing_inputs():
    a = np.ones((2, 4))
    with pytest.raises(ValueError):
        abs_diff_excess_bootstrap((a, a), [])
    with pytest.raises(ValueError):
        abs_diff_excess_bootstrap((a, a), [(a, np.ones((2, 5)))])
    with pytest.raises(ValueError):
        abs_diff_excess_bootstrap((np.ones(4), np.ones(4)), [(np.ones(4), np.ones(4))])
