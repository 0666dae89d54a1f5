"""Statistics a reviewer accepts for success rates on fixed tasks: pure, numbers in, numbers out.

- `wilson_interval(k, n)`: the Wilson score 95 % interval of a proportion k / n (one run's
  success on its n tasks); unlike the normal approximation it stays inside [0, 1] and is honest
  at 0 % or 100 %.
- `seed_summary(values)`: across seeds, the mean with a Student's t 95 % interval when there are
  at least 3 seeds; with 1 or 2 the per-seed values and their range only (a t interval on one
  degree of freedom is +-12.7 standard deviations: [-345, 404] % for two runs at 0 and 59 %).
- `mcnemar_exact(b, c)`: the exact two-sided McNemar test of two arms on the same tasks, from the
  discordant counts (b: tasks only arm A solved; c: only arm B solved). p = min(1, 2 P[X <= min]),
  X ~ Binomial(b + c, 1/2).
- `paired_bootstrap(pairs)`: the mean per-task success difference A - B (points) over seeds and
  its 95 % percentile interval, resampling seeds with replacement and, within each drawn seed,
  its tasks with replacement (the two arms' outcomes on a task stay paired).
- `last_k_mean(curve, k)`: the mean success of a curve's last k checkpoints.
- `abs_diff_excess_bootstrap(ours, noise)`: how much further apart two runs are, checkpoint by
  checkpoint, than reference pairs of runs are, with a 95 % interval from resampling the tasks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dclpp_dist.evaluation.metrics import confidence_interval_95

Z_975 = 1.959963984540054
"""The standard normal's 97.5 % quantile."""
MIN_SEEDS_FOR_T = 3
"""Fewest seeds for which `seed_summary` gives a t interval."""


def wilson_interval(k: int, n: int, z: float = Z_975) -> tuple[float, float]:
    """(low, high) of the Wilson score interval for k successes in n trials, as proportions."""
    if n <= 0 or not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n and n > 0 (got k={k}, n={n})")
    p = k / n
    z2 = z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class SeedSummary:
    """Final success across seeds (%): the mean always; a t interval only from 3 seeds on."""

    n: int
    mean: float
    low: float | None
    """t interval's low end, None with fewer than `MIN_SEEDS_FOR_T` seeds."""
    high: float | None
    minimum: float
    maximum: float

    def describe(self) -> str:
        """'65.5 [33.7, 97.3]' from 3 seeds on, else 'range 59.0–68.0' (or the value)."""
        if self.low is not None:
            return f"{self.mean:.1f} [{self.low:.1f}, {self.high:.1f}]"
        if self.n == 1:
            return f"{self.mean:.1f} (1 seed)"
        return f"{self.mean:.1f} (range {self.minimum:.1f}–{self.maximum:.1f})"


def seed_summary(values: Sequence[float]) -> SeedSummary:
    xs = [float(v) for v in values]
    if not xs:
        raise ValueError("seed summary of no values")
    mean, low, high = confidence_interval_95(xs)
    if len(xs) < MIN_SEEDS_FOR_T:
        low = high = None
    return SeedSummary(len(xs), mean, low, high, min(xs), max(xs))


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value from the discordant counts b and c (1.0 when b = c = 0)."""
    if b < 0 or c < 0:
        raise ValueError("discordant counts must be >= 0")
    n = b + c
    if n == 0:
        return 1.0
    # Sum in log space: C(n, i) / 2^n underflows for large n when done naively.
    tail = sum(
        math.exp(math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) - n * math.log(2))
        for i in range(min(b, c) + 1)
    )
    return min(1.0, 2.0 * tail)


@dataclass(frozen=True)
class PairedComparison:
    """Arm A against arm B on the same tasks, over one or more seeds."""

    n_seeds: int
    n_tasks: int
    """Paired tasks summed over the seeds."""
    mean_diff_points: float
    """Mean of (A solved) - (B solved) over all paired tasks, in success points."""
    low_points: float
    high_points: float
    """95 % bootstrap percentile interval of the mean difference [points]."""


def paired_bootstrap(
    pairs: Sequence[tuple[Sequence[bool], Sequence[bool]]],
    n_resamples: int = 10_000,
    seed: int = 0,
) -> PairedComparison:
    """`pairs`: per seed, (A's outcomes, B's outcomes) on the same tasks in the same order.

    The statistic is the mean over seeds of each seed's mean difference (equal weight per seed,
    which is also the mean over tasks when seeds have equal task counts). Deterministic for a
    given `seed` (numpy's PCG64 generator)."""
    if not pairs:
        raise ValueError("no paired seeds")
    diffs = []
    for a, b in pairs:
        if len(a) != len(b) or not len(a):
            raise ValueError("each seed needs the same, non-zero number of tasks for both arms")
        diffs.append(np.asarray(a, dtype=float) - np.asarray(b, dtype=float))
    point = float(np.mean([d.mean() for d in diffs]))
    rng = np.random.default_rng(seed)
    stats = np.empty(n_resamples)
    for r in range(n_resamples):
        drawn = rng.integers(0, len(diffs), size=len(diffs))
        stats[r] = np.mean(
            [diffs[i][rng.integers(0, len(diffs[i]), len(diffs[i]))].mean() for i in drawn]
        )
    low, high = np.percentile(stats, [2.5, 97.5])
    return PairedComparison(
        n_seeds=len(diffs),
        n_tasks=sum(len(d) for d in diffs),
        mean_diff_points=100.0 * point,
        low_points=100.0 * float(low),
        high_points=100.0 * float(high),
    )


def last_k_mean(curve: Sequence[tuple[int, float]], k: int = 5) -> tuple[float, int]:
    """(mean success, checkpoints averaged) over the last `k` points of `curve` [(steps, %)]."""
    if not curve or k < 1:
        raise ValueError("need a non-empty curve and k >= 1")
    tail = sorted(curve)[-k:]
    return sum(s for _, s in tail) / len(tail), len(tail)


@dataclass(frozen=True)
class ExcessInterval:
    """`abs_diff_excess_bootstrap`'s answer [points]."""

    excess_points: float
    low_points: float
    high_points: float
    n_checkpoints: int
    n_tasks: int


def abs_diff_excess_bootstrap(
    ours: tuple[np.ndarray, np.ndarray],
    noise: Sequence[tuple[np.ndarray, np.ndarray]],
    n_resamples: int = 10_000,
    seed: int = 0,
) -> ExcessInterval:
    """Each array is a success matrix [checkpoint, task] (1 solved, 0 not); all of them on the
    same checkpoints and the same tasks in the same order. `ours` is (A, B), `noise` the
    reference pairs (X_p, Y_p):

        E = mean_c |mean_t (A_ct - B_ct)|  -  mean_p mean_c |mean_t (X_pct - Y_pct)|   [points]

    E <= 0 when A and B are no further apart than the reference pairs. The interval resamples
    the tasks with replacement, one draw shared by every checkpoint and every run (a task is
    as hard for one run as for another, so the pairing is kept); 95 % percentile. It covers the
    sampling of the tasks, not the spread of training seeds, of which the reference pairs are
    the only measure. Deterministic for a given `seed` (numpy's PCG64 generator)."""
    diffs = [np.asarray(a, dtype=float) - np.asarray(b, dtype=float) for a, b in [ours, *noise]]
    shape = diffs[0].shape
    if not noise or len(shape) != 2 or 0 in shape or any(d.shape != shape for d in diffs):
        raise ValueError("need reference pairs and equal, non-empty [checkpoint, task] matrices")
    n_tasks = shape[1]

    def excess(weights: np.ndarray) -> np.ndarray:
        # weights [resample, task]: how often each task was drawn; the drawn mean over tasks
        # of every checkpoint's difference is then one matrix product.
        means = [np.abs(d @ weights.T / n_tasks).mean(axis=0) for d in diffs]
        return means[0] - np.mean(means[1:], axis=0)

    point = float(excess(np.ones((1, n_tasks)))[0])
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, n_tasks, size=(n_resamples, n_tasks))
    weights = np.zeros((n_resamples, n_tasks))
    np.add.at(weights, (np.arange(n_resamples)[:, None], draws), 1.0)
    low, high = np.percentile(excess(weights), [2.5, 97.5])
    return ExcessInterval(100.0 * point, 100.0 * float(low), 100.0 * float(high), shape[0], n_tasks)
