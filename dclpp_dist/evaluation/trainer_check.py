"""Does the distributed trainer learn as well as the serial one? (issue 24, item 2.4)

One arm and seed trained both ways (`runs.split_by_trainer` makes the distributed runs an arm
'+distributed') is compared task by task at every checkpoint both evaluated. The yardstick is
the serial arm's own seed-to-seed difference over the same checkpoints: two runs of one
trainer differ by that much for no reason but their seed, and the two trainers of one seed take
different actions from the first update on (actor and learner interleave differently), so they
are in effect two draws as well. The rule, stated before any result:

    agreement within seed-to-seed noise  <=>  mean |success_dist - success_serial| over the
    shared checkpoints  <=  mean |success_seed_i - success_seed_j| of the serial arm over those
    same checkpoints (averaged over its seed pairs)

Same checkpoints, because the seeds' difference depends on the stage of learning: a
distributed run that is still going (say at 50k of 200k) is judged against the serial seeds'
difference up to 50k, not over their whole curves. Once it has every checkpoint the two sets
are one. Without a second serial seed there is no yardstick, and the check says so instead of
judging.

Beside the rule, not part of it: the excess (mean |difference| minus the yardstick) with a 95 %
interval from resampling the tasks (`statistics.abs_diff_excess_bootstrap`), since two means
over one seed pair can fall either side of each other by chance; and the distributed run
against each other serial seed, which a run that is just another draw lies as far from.

    checks = trainer_checks(runs)          # one TrainerCheck per (scenario, arm, seed)
    checks[0].mean_abs_diff_points, checks[0].noise_abs_diff_points, checks[0].verdict
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from dclpp_dist.evaluation.markdown import table
from dclpp_dist.evaluation.paired import PairedSeed, pair_at, shared_checkpoints, task_successes
from dclpp_dist.evaluation.runs import RunResults
from dclpp_dist.evaluation.statistics import ExcessInterval, abs_diff_excess_bootstrap

DISTRIBUTED_SUFFIX = "+distributed"
"""What `runs.split_by_trainer` appends to a distributed run's arm."""
SIGNIFICANCE = 0.05
"""A checkpoint counts as 'differs' when its exact McNemar p is below this (reported, not the
rule: with 20 checkpoints one such is expected by chance)."""


def checkpoint_pairs(a: RunResults, b: RunResults) -> list[PairedSeed]:
    """A against B at every checkpoint both evaluated, oldest first (tasks both played)."""
    pairs = (pair_at(a, b, steps) for steps in shared_checkpoints(a, b))
    return [p for p in pairs if p is not None]


def diff_points(p: PairedSeed) -> float:
    """A's success minus B's at one checkpoint [points]."""
    return 100.0 * (p.a_successes - p.b_successes) / p.n_tasks


def discordant_pct(p: PairedSeed) -> float:
    """Tasks one run solved and the other did not [% of the shared tasks]."""
    return 100.0 * (p.only_a + p.only_b) / p.n_tasks


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


@dataclass(frozen=True)
class SeedNoise:
    """Two seeds of the serial arm against each other, checkpoint by checkpoint."""

    seeds: tuple[int, int]
    pairs: tuple[PairedSeed, ...]

    @property
    def abs_diff_by_step(self) -> dict[int, float]:
        return {p.env_steps: abs(diff_points(p)) for p in self.pairs}


@dataclass(frozen=True)
class TrainerCheck:
    """Distributed (A) against serial (B) for one scenario, arm and seed."""

    scenario: str
    serial_label: str
    seed: int
    pairs: tuple[PairedSeed, ...]
    noise: tuple[SeedNoise, ...]
    excess: ExcessInterval | None = None
    """mean_abs_diff_points - noise_abs_diff_points with its interval over tasks (None without
    a yardstick, or where the runs share no checkpoint and task)."""
    other_seeds: tuple[tuple[int, float], ...] = ()
    """(serial seed, mean |distributed - that seed| [points]) at the judged checkpoints, for
    the serial arm's other seeds."""

    @property
    def mean_diff_points(self) -> float | None:
        """Distributed minus serial, mean over the shared checkpoints [points]."""
        return _mean([diff_points(p) for p in self.pairs])

    @property
    def mean_abs_diff_points(self) -> float | None:
        return _mean([abs(diff_points(p)) for p in self.pairs])

    @property
    def mean_discordant_pct(self) -> float | None:
        return _mean([discordant_pct(p) for p in self.pairs])

    @property
    def noise_abs_diff_points(self) -> float | None:
        """The yardstick: the serial arm's mean |seed_i - seed_j| (mean over seed pairs)."""
        per_pair = [_mean(list(n.abs_diff_by_step.values())) for n in self.noise]
        return _mean([v for v in per_pair if v is not None])

    @property
    def noise_discordant_pct(self) -> float | None:
        return _mean([discordant_pct(p) for n in self.noise for p in n.pairs])

    @property
    def differing_checkpoints(self) -> int:
        return sum(1 for p in self.pairs if p.p_value < SIGNIFICANCE)

    @property
    def verdict(self) -> str:
        ours, noise = self.mean_abs_diff_points, self.noise_abs_diff_points
        if ours is None:
            return "no shared checkpoint"
        if noise is None:
            return "no yardstick yet: a second serial seed of this arm is needed"
        if ours <= noise:
            return "agree within seed-to-seed noise"
        return "differ by more than seed-to-seed noise"


def trainer_checks(runs: list[RunResults]) -> list[TrainerCheck]:
    """Every distributed run that has a serial run of the same scenario, arm and seed."""
    evaluated = [r for r in runs if r.evaluated]
    serial = {(r.scenario, r.arm, r.run_seed): r for r in evaluated}
    checks = []
    for dist in evaluated:
        if not dist.arm.endswith(DISTRIBUTED_SUFFIX):
            continue
        arm = dist.arm[: -len(DISTRIBUTED_SUFFIX)]
        partner = serial.get((dist.scenario, arm, dist.run_seed))
        if partner is None:
            continue
        pairs = tuple(checkpoint_pairs(dist, partner))
        judged_steps = {p.env_steps for p in pairs}
        seeds = sorted(
            (r for r in evaluated if r.scenario == dist.scenario and r.arm == arm),
            key=lambda r: r.run_seed,
        )
        noise = tuple(
            SeedNoise(
                (a.run_seed, b.run_seed),
                tuple(p for p in checkpoint_pairs(a, b) if p.env_steps in judged_steps),
            )
            for a, b in combinations(seeds, 2)
        )
        noise = tuple(n for n in noise if n.pairs)
        others = []
        for r in seeds:
            if r.run_seed != dist.run_seed:
                mean = _mean(
                    [
                        abs(diff_points(p))
                        for p in checkpoint_pairs(dist, r)
                        if p.env_steps in judged_steps
                    ]
                )
                if mean is not None:
                    others.append((r.run_seed, mean))
        checks.append(
            TrainerCheck(
                scenario=dist.scenario,
                serial_label=partner.label,
                seed=dist.run_seed,
                pairs=pairs,
                noise=noise,
                excess=_excess(dist, partner, seeds, judged_steps) if noise else None,
                other_seeds=tuple(others),
            )
        )
    return checks


def _excess(
    dist: RunResults, partner: RunResults, seeds: list[RunResults], steps: set[int]
) -> ExcessInterval | None:
    """The excess over the yardstick on the judged checkpoints and tasks every run shares (the
    bootstrap needs one task draw for all of them)."""
    runs = [dist, partner, *seeds]
    found = {(id(r), s): r.evaluation_at(s) for r in runs for s in steps}
    shared = [s for s in sorted(steps) if all(found[(id(r), s)] is not None for r in runs)]
    solved = {
        key: task_successes(e) for key, e in found.items() if e is not None and key[1] in shared
    }
    tasks = sorted(set.intersection(*(set(v) for v in solved.values()))) if solved else []
    if not tasks:
        return None

    def matrix(r: RunResults) -> np.ndarray:
        return np.array([[solved[(id(r), s)][t] for t in tasks] for s in shared], dtype=float)

    return abs_diff_excess_bootstrap(
        (matrix(dist), matrix(partner)),
        [(matrix(a), matrix(b)) for a, b in combinations(seeds, 2)],
    )


def _cell(value: float | None, fmt: str = "{:.1f}") -> str:
    return "—" if value is None else fmt.format(value)


def trainer_check_markdown(check: TrainerCheck) -> str:
    """The per-checkpoint table and the verdict line of one check."""
    noise_by_step: dict[int, list[float]] = {}
    for n in check.noise:
        for steps, d in n.abs_diff_by_step.items():
            noise_by_step.setdefault(steps, []).append(d)
    lines = [
        [
            f"{p.env_steps:,}",
            f"{100.0 * p.b_successes / p.n_tasks:.1f}",
            f"{100.0 * p.a_successes / p.n_tasks:.1f}",
            f"{diff_points(p):+.1f}",
            str(p.only_b),
            str(p.only_a),
            f"{p.p_value:.3g}",
            _cell(_mean(noise_by_step.get(p.env_steps, []))),
        ]
        for p in check.pairs
    ]
    head = [
        "Checkpoint",
        "Serial success",
        "Distributed success",
        "Distributed − serial (points)",
        "Only serial",
        "Only distributed",
        "McNemar p",
        "Serial seed-to-seed |difference| (points)",
    ]
    seeds = ", ".join(f"{n.seeds[0]} and {n.seeds[1]}" for n in check.noise) or "none"
    summary = (
        f"Over {len(check.pairs)} shared checkpoints: distributed − serial "
        f"{_cell(check.mean_diff_points, '{:+.1f}')} points on average, mean |difference| "
        f"{_cell(check.mean_abs_diff_points)} points, {_cell(check.mean_discordant_pct)} % of "
        f"tasks solved by one only, McNemar p < {SIGNIFICANCE:g} at "
        f"{check.differing_checkpoints} of {len(check.pairs)}. The serial arm's seeds "
        f"({seeds}) at those checkpoints: mean |difference| "
        f"{_cell(check.noise_abs_diff_points)} points, "
        f"{_cell(check.noise_discordant_pct)} % of tasks solved by one only. "
        f"**Verdict: {check.verdict}.**"
    )
    if check.excess is not None:
        e = check.excess
        summary += (
            f" Beside the rule: the excess of the mean |difference| over the seeds' is "
            f"{e.excess_points:+.1f} points [{e.low_points:+.1f}, {e.high_points:+.1f}] (95 % "
            f"bootstrap over tasks, on the {e.n_checkpoints} checkpoints and {e.n_tasks} tasks "
            f"every run shares)"
        )
        summary += "".join(
            f"; distributed against serial seed {seed}: mean |difference| {d:.1f} points"
            for seed, d in check.other_seeds
        )
        summary += "."
    summary += "\n"

    return table(head, lines) + "\n" + summary
