"""Training collapse, split in two: an *outcome* (did the policy's success fall and stay down?)
and *diagnostics* (what happened inside the optimiser), from a run's success curve and health.

Outcome: a run is collapsed from checkpoint k on when its evaluated success at k and at every
later checkpoint is more than `drop_points` (30) points below its best success before k. Only
this marks a run in a table (†): a run that learned is never marked, whatever its optimiser did.

Diagnostics, each reported beside the outcome:
- the critic's (or actor's) Adam second moment held non-finite elements from checkpoint k on
  (Adam then divides by inf: those parameters never move again). The health files count the
  elements and, since session 12, how many belong to eq. 5/9's encoding parameters (alpha),
  so that "alpha's optimiser state overflowed, 1 element; the rest of the critic finite" is
  told apart from a critic that blew up;
- `run.stop_on_nonfinite` stopped the run (the run log's "failed" event).
Pure: lists in, a verdict out.

    verdict = collapse_verdict([(10_000, 48.0), (20_000, 12.0), (30_000, 0.0)],
                               {10_000: {"critic_optim_nonfinite": 1.0,
                                         "critic_optim_nonfinite_encoding": 1.0}})
    verdict.collapsed_at_env_steps   # 20000: 12 and 0 are both > 30 points below 48
    verdict.diagnostics()            # ["critic: alpha's optimiser state overflowed ..."]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

DROP_POINTS = 30.0
"""A fall of more than this many success points from the best, kept to the end, is a collapse."""


@dataclass(frozen=True)
class OptimiserOverflow:
    """Non-finite Adam second-moment elements of one network, first seen at a checkpoint."""

    network: str
    """'critic' or 'actor'."""
    first_env_steps: int
    elements: int | None
    """Non-finite elements at the newest checkpoint that has them (None: not recorded)."""
    encoding_elements: int | None
    """How many of them are the encoding's (alpha's); None in health files written before the
    count existed."""
    frozen_alpha_m: float | None = None
    """alpha's value when it stayed exactly constant from the first flagged checkpoint on (what
    a frozen Adam state leaves), else None."""

    def describe(self) -> str:
        where = f"from {self.first_env_steps:,} env steps"
        n = self.elements
        if n is not None and self.encoding_elements is not None:
            if self.encoding_elements == n:
                return (
                    f"{self.network}: alpha's optimiser state overflowed ({n} element(s)) "
                    f"{where}; the rest of the {self.network} finite"
                )
            return (
                f"{self.network}: optimiser state non-finite in {n} element(s) {where}, "
                f"{self.encoding_elements} of them alpha's"
            )
        frozen = (
            f"; its alpha stayed at {self.frozen_alpha_m:+.4f} m from then on, as a frozen "
            f"Adam state leaves it"
            if self.frozen_alpha_m is not None
            else ""
        )
        count = f"{n} element(s)" if n is not None else "some elements"
        return (
            f"{self.network}: optimiser state non-finite in {count} {where} (this run's "
            f"health files do not say which parameter{frozen})"
        )


@dataclass(frozen=True)
class CollapseVerdict:
    collapsed_at_env_steps: int | None
    """First checkpoint of the collapsed tail, None when the run did not collapse."""
    best_success: float | None
    """Best success (%) before the collapse (over the whole curve when there was none)."""
    checkpoints_collapsed: int
    """How many evaluated checkpoints the collapsed tail spans."""
    overflows: tuple[OptimiserOverflow, ...] = field(default_factory=tuple)
    """Networks whose optimiser state went non-finite (a diagnostic, not an outcome)."""
    stopped_non_finite_at_env_steps: int | None = None
    """Env steps at which `run.stop_on_nonfinite` stopped the run, None if it did not."""
    stop_reason: str | None = None
    """That stop's one line (`training stopped: non-finite ...`)."""

    @property
    def collapsed(self) -> bool:
        """The outcome flag (†): success fell more than DROP_POINTS below its best and stayed."""
        return self.collapsed_at_env_steps is not None

    @property
    def critic_frozen_at_env_steps(self) -> int | None:
        return next((o.first_env_steps for o in self.overflows if o.network == "critic"), None)

    def describe(self) -> str:
        """The outcome in a phrase ('' when the run did not collapse)."""
        if self.collapsed_at_env_steps is None:
            return ""
        return (
            f"collapsed at {self.collapsed_at_env_steps:,} env steps (success fell "
            f"> {DROP_POINTS:.0f} points below its best {self.best_success:.0f} % "
            f"and stayed there for {self.checkpoints_collapsed} checkpoint(s))"
        )

    def diagnostics(self) -> list[str]:
        """What happened inside the optimiser, one phrase each (empty when nothing did)."""
        out = [o.describe() for o in self.overflows]
        if self.stopped_non_finite_at_env_steps is not None:
            out.append(
                f"stopped by run.stop_on_nonfinite at {self.stopped_non_finite_at_env_steps:,} "
                f'env steps ("{self.stop_reason}")'
            )
        return out


def _bad(value) -> bool:
    return value is None or not math.isfinite(value) or value > 0


def _overflow(network: str, health: dict[int, dict[str, float]]) -> OptimiserOverflow | None:
    key = f"{network}_optim_nonfinite"
    flagged = [s for s in sorted(health) if key in health[s] and _bad(health[s][key])]
    if not flagged:
        return None
    newest = health[flagged[-1]]

    def count(name: str) -> int | None:
        v = newest.get(name)
        return int(v) if v is not None and math.isfinite(v) else None

    alphas = [health[s].get(f"{network}_alpha") for s in sorted(health) if s >= flagged[0]]
    frozen = alphas[0] if alphas and alphas[0] is not None and len(set(alphas)) == 1 else None
    return OptimiserOverflow(
        network=network,
        first_env_steps=flagged[0],
        elements=count(key),
        encoding_elements=count(f"{key}_encoding"),
        frozen_alpha_m=frozen if len(alphas) > 1 else None,
    )


def collapse_verdict(
    curve: list[tuple[int, float]],
    health: dict[int, dict[str, float]] | None = None,
    drop_points: float = DROP_POINTS,
    stopped_non_finite: tuple[int, str] | None = None,
) -> CollapseVerdict:
    """The verdict for `curve` [(env_steps, success %)], `health` {env_steps: health record} and
    `stopped_non_finite` (env steps, reason) of a non-finite stop, None when there was none."""
    points = sorted(curve)
    collapsed_at, best_before = None, None
    # Scan from the start: the collapsed tail is the longest suffix every point of which lies
    # more than `drop_points` below the best success before that suffix.
    for start in range(1, len(points)):
        best = max(s for _, s in points[:start])
        if all(best - s > drop_points for _, s in points[start:]):
            collapsed_at, best_before = points[start][0], best
            break
    health = health or {}
    overflows = tuple(o for o in (_overflow(n, health) for n in ("critic", "actor")) if o)
    best_any = max((s for _, s in points), default=None)
    n_tail = sum(1 for steps, _ in points if collapsed_at is not None and steps >= collapsed_at)
    return CollapseVerdict(
        collapsed_at_env_steps=collapsed_at,
        best_success=best_before if collapsed_at is not None else best_any,
        checkpoints_collapsed=n_tail,
        overflows=overflows,
        stopped_non_finite_at_env_steps=(
            None if stopped_non_finite is None else int(stopped_non_finite[0])
        ),
        stop_reason=None if stopped_non_finite is None else stopped_non_finite[1],
    )
