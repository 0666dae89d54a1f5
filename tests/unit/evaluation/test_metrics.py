import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dclpp_dist.evaluation.metrics import (
    OUTCOMES,
    confidence_interval_95,
    outcome,
    summarize_episodes,
    t_quantile_975,
)


def episode(
    seed=4_000_001,
    limit=1.0,
    arrived=False,
    collided=False,
    left_world=False,
    truncated=False,
    time_s=10.0,
    path_length_m=12.0,
    steps=100,
):
    return {
        "task_seed": seed,
        "speed_limit_mps": limit,
        "steps": steps,
        "time_s": time_s,
        "path_length_m": path_length_m,
        "arrived": arrived,
        "collided": collided,
        "left_world": left_world,
        "truncated": truncated,
    }


def validation_set():
    """The 100 validation tasks (33/33/34 per limit) with a known outcome pattern."""
    eps = []
    for i in range(100):
        limit = 1.0 if i < 33 else 2.0 if i < 66 else 3.0
        kind = i % 4
        eps.append(
            episode(
                seed=4_000_001 + i,
                limit=limit,
                arrived=kind == 0,
                collided=kind == 1,
                left_world=kind == 2,
                truncated=kind == 3,
                time_s=float(i),
                path_length_m=2.0 * i,
            )
        )
    return eps


def test_precedence_collision_over_arrival_and_terminal_over_truncation():
    assert outcome(episode(arrived=True, collided=True)) == "collision"
    assert outcome(episode(arrived=True, left_world=True)) == "left_world"
    assert outcome(episode(collided=True, left_world=True)) == "collision"
    assert outcome(episode(arrived=True, truncated=True)) == "success"
    assert outcome(episode(collided=True, truncated=True)) == "collision"
    assert outcome(episode(truncated=True)) == "timeout"


def test_episode_without_outcome_is_rejected():
    with pytest.raises(ValueError, match="no outcome"):
        summarize_episodes([episode()])


def test_missing_field_and_empty_input_are_rejected():
    bad = episode(arrived=True)
    del bad["time_s"]
    with pytest.raises(ValueError, match="time_s"):
        summarize_episodes([bad])
    with pytest.raises(ValueError):
        summarize_episodes([])


def test_validation_set_counts_rates_and_breakdown():
    m = summarize_episodes(validation_set())
    assert m["n_tasks"] == 100
    assert m["counts"] == {"success": 25, "collision": 25, "left_world": 25, "timeout": 25}
    assert m["rates"]["success"] == 0.25
    assert list(m["by_speed_limit"]) == ["1.0", "2.0", "3.0"]
    assert [b["n_tasks"] for b in m["by_speed_limit"].values()] == [33, 33, 34]
    # i = 0, 4, ..., 32 are successes at limit 1: 9 of them; times 0..32 step 4, mean 16.
    one = m["by_speed_limit"]["1.0"]
    assert one["counts"]["success"] == 9
    assert one["mean_time_to_goal_s"] == pytest.approx(16.0)
    assert one["mean_path_length_m"] == pytest.approx(32.0)
    # All successes: i = 0, 4, ..., 96, mean 48.
    assert m["mean_time_to_goal_s"] == pytest.approx(48.0)


def test_means_are_none_without_success():
    m = summarize_episodes([episode(collided=True), episode(truncated=True, limit=2)])
    assert m["mean_time_to_goal_s"] is None and m["mean_path_length_m"] is None
    assert m["by_speed_limit"]["2.0"]["mean_path_length_m"] is None


flags = st.fixed_dictionaries(
    {k: st.booleans() for k in ("arrived", "collided", "left_world", "truncated")}
)
episodes = st.lists(
    st.tuples(flags, st.sampled_from([1.0, 2.0, 3.0]))
    .filter(lambda t: any(t[0].values()))
    .map(lambda t: episode(limit=t[1], **t[0])),
    min_size=1,
    max_size=60,
)


@given(episodes)
def test_categories_are_exclusive_and_breakdown_adds_up(eps):
    m = summarize_episodes(eps)
    assert sum(m["counts"].values()) == m["n_tasks"] == len(eps)
    assert math.isclose(sum(m["rates"].values()), 1.0)
    blocks = m["by_speed_limit"].values()
    assert sum(b["n_tasks"] for b in blocks) == m["n_tasks"]
    for name in OUTCOMES:
        assert sum(b["counts"][name] for b in blocks) == m["counts"][name]
    for b in blocks:
        assert sum(b["counts"].values()) == b["n_tasks"]


def test_ci_n2_hand_computed():
    # mean 70, sd = sqrt((6^2 + 6^2) / 1) = 8.485281, half = 12.706205 * 8.485281 / sqrt(2)
    mean, low, high = confidence_interval_95([64.0, 76.0])
    assert mean == 70.0
    assert high - mean == pytest.approx(12.706205 * 6.0, abs=1e-6)
    assert low == pytest.approx(70.0 - 76.237230, abs=1e-5)


def test_ci_n5_hand_computed():
    # 1..5: mean 3, sd = sqrt(2.5) = 1.581139, half = 2.776445 * 1.581139 / sqrt(5) = 1.963243
    mean, low, high = confidence_interval_95([1, 2, 3, 4, 5])
    assert mean == 3.0
    assert low == pytest.approx(3.0 - 1.963243, abs=1e-6)
    assert high == pytest.approx(3.0 + 1.963243, abs=1e-6)


def test_ci_single_value_and_constant_values():
    assert confidence_interval_95([42.0]) == (42.0, None, None)
    assert confidence_interval_95([42.0, 42.0]) == (42.0, 42.0, 42.0)
    with pytest.raises(ValueError):
        confidence_interval_95([])


def test_t_quantile_known_values_and_continuity():
    assert t_quantile_975(1) == 12.706205
    assert t_quantile_975(30) == 2.042272
    assert t_quantile_975(31) == pytest.approx(2.039513, abs=1e-6)
    assert t_quantile_975(120) == pytest.approx(1.979930, abs=1e-6)
    assert t_quantile_975(10**6) == pytest.approx(1.959966, abs=1e-6)
    with pytest.raises(ValueError):
        t_quantile_975(0)


def test_t_quantile_matches_scipy():
    stats = pytest.importorskip("scipy.stats")
    for df in list(range(1, 80)) + [100, 500, 5000]:
        assert t_quantile_975(df) == pytest.approx(stats.t.ppf(0.975, df), abs=1e-6)
