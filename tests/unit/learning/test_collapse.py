"""The collapse rule: a fall of more than 30 points from the best that lasts, or a frozen critic."""

import math

from dclpp_dist.learning.collapse import collapse_verdict


def test_fall_that_stays_is_a_collapse_from_its_first_checkpoint():
    v = collapse_verdict([(10_000, 48.0), (20_000, 12.0), (30_000, 0.0), (40_000, 17.0)])
    assert v.collapsed and v.collapsed_at_env_steps == 20_000
    assert v.best_success == 48.0 and v.checkpoints_collapsed == 3
    assert "20,000" in v.describe()


def test_recovery_or_a_fall_of_30_points_exactly_is_no_collapse():
    assert not collapse_verdict([(1, 10.0), (2, 50.0), (3, 15.0), (4, 60.0)]).collapsed
    assert not collapse_verdict([(1, 50.0), (2, 20.0), (3, 20.0)]).collapsed  # 30, not > 30
    assert not collapse_verdict([(1, 0.0), (2, 0.0), (3, 0.0)]).collapsed  # never learned
    assert not collapse_verdict([]).collapsed


def test_order_of_the_curve_does_not_matter():
    a = collapse_verdict([(30, 0.0), (10, 60.0), (20, 70.0)])
    assert a.collapsed_at_env_steps == 30 and a.best_success == 70.0


def test_non_finite_critic_optimiser_state_is_a_frozen_critic():
    health = {
        10_000: {"critic_optim_nonfinite": 0.0},
        20_000: {"critic_optim_nonfinite": 3.0},
        30_000: {"critic_optim_nonfinite": 3.0},
    }
    v = collapse_verdict([(10_000, 40.0), (20_000, 38.0), (30_000, 41.0)], health)
    assert v.collapsed and v.collapsed_at_env_steps is None
    assert v.critic_frozen_at_env_steps == 20_000
    nan = collapse_verdict([(1, 1.0)], {1: {"critic_optim_nonfinite": math.nan}})
    assert nan.critic_frozen_at_env_steps == 1


def test_a_stop_on_a_non_finite_value_is_a_collapse_even_with_a_healthy_curve():
    reason = "training stopped: non-finite loss loss_qvalue after 2500 updates"
    v = collapse_verdict(
        [(1_000, 40.0), (2_000, 45.0)],
        {2_000: {"critic_optim_nonfinite": 0.0}},
        stopped_non_finite=(2_517, reason),
    )
    assert v.collapsed and v.collapsed_at_env_steps is None
    assert v.critic_frozen_at_env_steps is None and v.stopped_non_finite_at_env_steps == 2_517
    assert "2,517" in v.describe() and reason in v.describe()
    # No evaluated checkpoint at all (a stop in the warm start) is still a verdict.
    assert collapse_verdict([], None, stopped_non_finite=(5_029, reason)).collapsed
    assert not collapse_verdict([(1_000, 40.0)], None, stopped_non_finite=None).collapsed
