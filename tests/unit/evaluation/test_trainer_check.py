from pathlib import Path

import pytest

from dclpp_dist.evaluation.runs import RunResults
from dclpp_dist.evaluation.trainer_check import (
    checkpoint_pairs,
    trainer_check_markdown,
    trainer_checks,
)

N_TASKS = 10


def evaluation(env_steps, solved, n=N_TASKS):
    """An evaluation document in which exactly the tasks `solved` (indices) succeed; the others
    collide, so that outcome precedence is exercised on both kinds."""
    episodes = [
        {
            "task_seed": 4_000_001 + i,
            "arrived": i in solved,
            "collided": i not in solved,
            "left_world": False,
            "truncated": False,
        }
        for i in range(n)
    ]
    return {
        "env_steps": env_steps,
        "n_tasks": n,
        "episodes": episodes,
        "metrics": {"rates": {"success": len(solved) / n}},
    }


def run(arm, seed, curve, label="Range (E3)"):
    return RunResults(
        run_dir=Path(f"/runs/{arm}_{seed}"),
        variant="e3",
        run_seed=seed,
        evals=[evaluation(steps, set(solved)) for steps, solved in curve],
        arm=arm,
        label=label,
        scenario="dense",
    )


SERIAL_1 = run("e3", 1, [(10_000, range(5)), (20_000, range(6))])
DIST_1 = run(
    "e3+distributed",
    1,
    # 30k has no serial partner and must not be paired.
    [(10_000, [0, 1, 2, 7]), (20_000, range(6)), (30_000, range(9))],
    label="Range (E3), distributed trainer",
)
SERIAL_2 = run("e3", 2, [(10_000, range(7)), (20_000, range(4))])


def test_pairs_are_the_checkpoints_both_evaluated_with_the_discordant_tasks_counted():
    pairs = checkpoint_pairs(DIST_1, SERIAL_1)
    assert [p.env_steps for p in pairs] == [10_000, 20_000]
    at_10k = pairs[0]
    assert (at_10k.a_successes, at_10k.b_successes) == (4, 5)
    # Tasks 3 and 4 only serial, task 7 only distributed.
    assert (at_10k.only_a, at_10k.only_b) == (1, 2)
    assert (pairs[1].only_a, pairs[1].only_b) == (0, 0)


def test_the_check_is_judged_against_the_serial_seed_to_seed_difference():
    (check,) = trainer_checks([SERIAL_1, SERIAL_2, DIST_1])
    assert check.seed == 1 and check.serial_label == "Range (E3)"
    # Distributed - serial: -10 points at 10k, 0 at 20k.
    assert check.mean_diff_points == -5.0
    assert check.mean_abs_diff_points == 5.0
    assert check.mean_discordant_pct == 15.0  # 3 of 10 tasks, then none
    # Serial seed 2 against seed 1: |70 - 50| and |40 - 60|.
    assert check.noise_abs_diff_points == 20.0
    assert check.verdict == "agree within seed-to-seed noise"
    # Beside the rule: the excess 5 - 20 on both checkpoints and all 10 tasks, and the
    # distributed run against serial seed 2: |40 - 70| and |60 - 40|.
    assert check.excess is not None
    assert check.excess.excess_points == pytest.approx(-15.0)
    assert (check.excess.n_checkpoints, check.excess.n_tasks) == (2, 10)
    assert check.other_seeds == ((2, 25.0),)
    summary = trainer_check_markdown(check)
    assert "the excess of the mean |difference| over the seeds' is -15.0 points [" in summary
    assert "distributed against serial seed 2: mean |difference| 25.0 points." in summary


def test_the_yardstick_takes_only_the_checkpoints_the_distributed_run_is_judged_at():
    # The serial seeds go on to 40k, where they differ by 100 points; the distributed run has
    # not reached it, so its verdict must not lean on that difference.
    seed_1 = run("e3", 1, [(10_000, range(5)), (20_000, range(6)), (40_000, [])])
    seed_2 = run("e3", 2, [(10_000, range(7)), (20_000, range(4)), (40_000, range(10))])
    (check,) = trainer_checks([seed_1, seed_2, DIST_1])
    assert [p.env_steps for p in check.pairs] == [10_000, 20_000]
    assert check.noise_abs_diff_points == 20.0  # not (20 + 20 + 100) / 3
    assert check.noise_discordant_pct == 20.0  # 2 of 10 tasks at 10k and at 20k


def test_a_difference_larger_than_the_seeds_one_is_called_so():
    far = run("e3+distributed", 1, [(10_000, []), (20_000, range(10))])
    (check,) = trainer_checks([SERIAL_1, SERIAL_2, far])
    assert check.mean_abs_diff_points == 45.0  # |0 - 50| and |100 - 60|
    assert check.verdict == "differ by more than seed-to-seed noise"


def test_without_a_second_serial_seed_there_is_no_verdict():
    (check,) = trainer_checks([SERIAL_1, DIST_1])
    assert check.noise_abs_diff_points is None
    assert check.verdict.startswith("no yardstick yet")
    assert check.excess is None and check.other_seeds == ()
    md = trainer_check_markdown(check)
    assert "| 10,000 | 50.0 | 40.0 | -10.0 | 2 | 1 |" in md
    assert md.rstrip().endswith(
        "**Verdict: no yardstick yet: a second serial seed of this arm is needed.**"
    )


def test_a_distributed_run_without_its_serial_seed_or_scenario_is_not_checked():
    other_seed = run("e3+distributed", 3, [(10_000, range(5))])
    elsewhere = RunResults(**{**DIST_1.__dict__, "scenario": "paper"})
    assert trainer_checks([SERIAL_1, SERIAL_2, other_seed, elsewhere]) == []
