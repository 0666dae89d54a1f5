"""Two arms compared task by task on the same seeds: exact McNemar per seed, and a bootstrap over
tasks and seeds of the mean success difference (`statistics.py` holds the math).

Two runs of the same seed are paired at the latest checkpoint both evaluated (so that a run
stopped at 30k is compared with the other at 30k, not at 200k), on the task seeds both played.
A task is a success when its outcome is `success` (metrics.outcome: collision > left world >
success > timeout).

    rows, overall = compare_arms(b0_runs, e3_runs)
    rows[0].p_value          # exact McNemar, seed by seed
    overall.mean_diff_points, overall.low_points, overall.high_points
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from dclpp_dist.evaluation.metrics import outcome
from dclpp_dist.evaluation.runs import RunResults
from dclpp_dist.evaluation.statistics import PairedComparison, mcnemar_exact, paired_bootstrap

BOOTSTRAP_RESAMPLES = 10_000


@dataclass(frozen=True)
class PairedSeed:
    """Arm A's run against arm B's run of one seed, at one checkpoint, on shared tasks."""

    seed: int
    env_steps: int
    n_tasks: int
    a_successes: int
    b_successes: int
    only_a: int
    """Tasks A solved and B did not (McNemar's b)."""
    only_b: int
    """Tasks B solved and A did not (McNemar's c)."""
    p_value: float
    a_outcomes: tuple[bool, ...]
    b_outcomes: tuple[bool, ...]


def task_successes(evaluation: dict[str, Any]) -> dict[int, bool]:
    """{task_seed: solved} of one evaluation document."""
    return {int(e["task_seed"]): outcome(e) == "success" for e in evaluation["episodes"]}


def pair_runs(a: RunResults, b: RunResults) -> PairedSeed | None:
    """A's and B's run of one seed at the latest checkpoint both evaluated (None if none is)."""
    shared = shared_checkpoints(a, b)
    return pair_at(a, b, shared[-1]) if shared else None


def shared_checkpoints(a: RunResults, b: RunResults) -> list[int]:
    """The env-step counts both runs evaluated, oldest first."""
    return sorted({e["env_steps"] for e in a.evals} & {e["env_steps"] for e in b.evals})


def pair_at(a: RunResults, b: RunResults, steps: int) -> PairedSeed | None:
    """A's and B's run at checkpoint `steps`, on the tasks both played (None if either lacks it,
    or they share no task)."""
    ea, eb = a.evaluation_at(steps), b.evaluation_at(steps)
    if ea is None or eb is None:
        return None
    sa, sb = task_successes(ea), task_successes(eb)
    tasks = sorted(set(sa) & set(sb))
    if not tasks:
        return None
    xa, xb = tuple(sa[t] for t in tasks), tuple(sb[t] for t in tasks)
    only_a = sum(1 for x, y in zip(xa, xb) if x and not y)
    only_b = sum(1 for x, y in zip(xa, xb) if y and not x)
    return PairedSeed(
        seed=a.run_seed,
        env_steps=steps,
        n_tasks=len(tasks),
        a_successes=sum(xa),
        b_successes=sum(xb),
        only_a=only_a,
        only_b=only_b,
        p_value=mcnemar_exact(only_a, only_b),
        a_outcomes=xa,
        b_outcomes=xb,
    )


def compare_arms(
    a_runs: list[RunResults], b_runs: list[RunResults], resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[list[PairedSeed], PairedComparison | None]:
    """Per-seed pairs of the seeds both arms evaluated, and the bootstrap over all of them."""
    b_by_seed = {r.run_seed: r for r in b_runs if r.evaluated}
    rows = []
    for a in sorted((r for r in a_runs if r.evaluated), key=lambda r: r.run_seed):
        b = b_by_seed.get(a.run_seed)
        paired = pair_runs(a, b) if b is not None else None
        if paired is not None:
            rows.append(paired)
    if not rows:
        return [], None
    overall = paired_bootstrap([(r.a_outcomes, r.b_outcomes) for r in rows], resamples)
    return rows, overall
