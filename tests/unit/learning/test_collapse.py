"""The collapse rule: an outcome (a fall of more than 30 points from the best that lasts) and
diagnostics (a non-finite optimiser state, a stop on a non-finite value) kept apart."""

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


def test_non_finite_critic_state_is_a_diagnostic_not_an_outcome():
    health = {
        10_000: {"critic_optim_nonfinite": 0.0},
        20_000: {"critic_optim_nonfinite": 3.0},
        30_000: {"critic_optim_nonfinite": 3.0},
    }
    v = collapse_verdict([(10_000, 40.0), (20_000, 38.0), (30_000, 41.0)], health)
    assert not v.collapsed and v.describe() == ""  # it learned: no dagger
    assert v.critic_frozen_at_env_steps == 20_000
    (line,) = v.diagnostics()
    assert "3 element(s)" in line and "20,000" in line and "do not say which" in line
    nan = collapse_verdict([(1, 1.0)], {1: {"critic_optim_nonfinite": math.nan}})
    assert nan.critic_frozen_at_env_steps == 1 and not nan.collapsed


def test_an_overflowed_alpha_is_told_apart_from_a_critic_that_blew_up():
    alpha_only = {10_000: {"critic_optim_nonfinite": 1.0, "critic_optim_nonfinite_encoding": 1.0}}
    v = collapse_verdict([(10_000, 59.0)], alpha_only)
    assert v.diagnostics() == [
        "critic: alpha's optimiser state overflowed (1 element(s)) from 10,000 env steps; "
        "the rest of the critic finite"
    ]
    more = {10_000: {"critic_optim_nonfinite": 5.0, "critic_optim_nonfinite_encoding": 1.0}}
    assert "5 element(s)" in collapse_verdict([], more).diagnostics()[0]
    assert "1 of them alpha's" in collapse_verdict([], more).diagnostics()[0]


def test_old_health_files_name_the_frozen_alpha_from_its_constant_value():
    # Health files before the encoding count: alpha exactly constant over the flagged
    # checkpoints is the footprint of a frozen Adam state (results/b0_s1).
    old = {s: {"critic_optim_nonfinite": 1.0, "critic_alpha": -0.0273} for s in (10, 20, 30)}
    (line,) = collapse_verdict([(10, 0.0), (20, 0.0), (30, 0.0)], old).diagnostics()
    assert "-0.0273 m" in line and "frozen Adam state" in line
    moving = {
        10: {"critic_optim_nonfinite": 1.0, "critic_alpha": -0.02},
        20: {"critic_optim_nonfinite": 1.0, "critic_alpha": -0.01},
    }
    assert "stayed" not in collapse_verdict([], moving).diagnostics()[0]


def test_a_stop_on_a_non_finite_value_is_a_diagnostic_even_with_a_healthy_curve():
    reason = "training stopped: non-finite loss loss_qvalue after 2500 updates"
    v = collapse_verdict(
        [(1_000, 40.0), (2_000, 45.0)],
        {2_000: {"critic_optim_nonfinite": 0.0}},
        stopped_non_finite=(2_517, reason),
    )
    assert not v.collapsed and v.collapsed_at_env_steps is None
    assert v.critic_frozen_at_env_steps is None and v.stopped_non_finite_at_env_steps == 2_517
    (line,) = v.diagnostics()
    assert "2,517" in line and reason in line
    # No evaluated checkpoint at all (a stop in the warm start) still has the diagnostic.
    assert collapse_verdict([], None, stopped_non_finite=(5_029, reason)).diagnostics()
    assert not collapse_verdict([(1_000, 40.0)], None, stopped_non_finite=None).diagnostics()
