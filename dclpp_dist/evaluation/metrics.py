"""Evaluation metrics (pure): episode outcomes, rates per speed limit, Student's t 95 % intervals.

An episode summary is a dict `{task_seed, speed_limit_mps, steps, time_s, path_length_m, arrived,
collided, left_world, truncated}` as the environment reports it. Every episode gets exactly one
outcome, by this precedence (first match wins):

    collision > left_world > success > timeout

Collision and leaving the world override arrival because the paper's arrival "requires goal
distance below 0.2 m without collision" (§III-D); a terminal event overrides truncation, so an
arrival on the last allowed step is a success. An episode with none of the four flags set is
rejected (ValueError): it ended for no recorded reason, which is a bug upstream.

Rates are fractions in [0, 1]; the report turns them into percent.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

OUTCOMES = ("success", "collision", "left_world", "timeout")
"""The four exclusive outcomes, in report order (precedence is in `outcome`)."""
EPISODE_FIELDS = (
    "task_seed",
    "speed_limit_mps",
    "steps",
    "time_s",
    "path_length_m",
    "arrived",
    "collided",
    "left_world",
    "truncated",
)
"""The keys every episode summary must have."""

_T975 = (
    12.706205,
    4.302653,
    3.182446,
    2.776445,
    2.570582,
    2.446912,
    2.364624,
    2.306004,
    2.262157,
    2.228139,
    2.200985,
    2.178813,
    2.160369,
    2.144787,
    2.131450,
    2.119905,
    2.109816,
    2.100922,
    2.093024,
    2.085963,
    2.079614,
    2.073873,
    2.068658,
    2.063899,
    2.059539,
    2.055529,
    2.051831,
    2.048407,
    2.045230,
    2.042272,
)
"""t_{0.975, df} for df = 1..30, to 6 decimals (computed with scipy.stats.t.ppf)."""
_Z975 = 1.959963984540054


def outcome(summary: dict[str, Any]) -> str:
    """The one outcome of an episode: "collision", "left_world", "success" or "timeout"."""
    if summary["collided"]:
        return "collision"
    if summary["left_world"]:
        return "left_world"
    if summary["arrived"]:
        return "success"
    if summary["truncated"]:
        return "timeout"
    raise ValueError(
        f"episode of task {summary.get('task_seed')} has no outcome "
        "(none of arrived, collided, left_world, truncated is set)"
    )


def speed_limit_key(speed_limit_mps: float) -> str:
    """The breakdown key of a speed limit: 1 -> "1.0"."""
    return str(float(speed_limit_mps))


def _mean_or_none(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def _block(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    outcomes = [outcome(s) for s in summaries]
    n = len(summaries)
    counts = {name: outcomes.count(name) for name in OUTCOMES}
    successes = [s for s, o in zip(summaries, outcomes) if o == "success"]
    return {
        "n_tasks": n,
        "counts": counts,
        "rates": {name: counts[name] / n for name in OUTCOMES},
        "mean_time_to_goal_s": _mean_or_none([float(s["time_s"]) for s in successes]),
        "mean_path_length_m": _mean_or_none([float(s["path_length_m"]) for s in successes]),
    }


def summarize_episodes(summaries: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Outcome counts and rates overall and per speed limit, and means over successful episodes.

    Returns `{n_tasks, counts: {outcome: int}, rates: {outcome: fraction}, mean_time_to_goal_s,
    mean_path_length_m, by_speed_limit: {"1.0": <same block without by_speed_limit>, ...}}`; the
    means are None when no episode succeeded. Counts add up to n_tasks, overall and per limit.
    """
    summaries = list(summaries)
    if not summaries:
        raise ValueError("no episodes to summarize")
    for i, s in enumerate(summaries):
        missing = [k for k in EPISODE_FIELDS if k not in s]
        if missing:
            raise ValueError(f"episode {i} lacks {', '.join(missing)}")
    by_limit: dict[str, list[dict[str, Any]]] = {}
    for s in sorted(summaries, key=lambda s: float(s["speed_limit_mps"])):
        by_limit.setdefault(speed_limit_key(s["speed_limit_mps"]), []).append(s)
    return {
        **_block(summaries),
        "by_speed_limit": {key: _block(group) for key, group in by_limit.items()},
    }


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with `df` degrees of freedom (two-sided 95 %).

    df 1..30 come from a table; beyond, the Cornish-Fisher expansion of Abramowitz & Stegun
    26.7.5 (four terms), which is within 4e-8 of the exact value for df > 30.
    """
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1 (got {df})")
    if df <= len(_T975):
        return _T975[df - 1]
    z, n = _Z975, float(df)
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / n + g2 / n**2 + g3 / n**3 + g4 / n**4


def confidence_interval_95(values: Sequence[float]) -> tuple[float, float | None, float | None]:
    """(mean, low, high): the mean and its two-sided 95 % Student's t interval.

    Uses the sample standard deviation (ddof = 1) and n - 1 degrees of freedom. With one value
    the interval is undefined and low, high are None.
    """
    xs = [float(v) for v in values]
    n = len(xs)
    if n == 0:
        raise ValueError("confidence interval of no values")
    mean = sum(xs) / n
    if n == 1:
        return mean, None, None
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / (n - 1))
    half = t_quantile_975(n - 1) * sd / math.sqrt(n)
    return mean, mean - half, mean + half
