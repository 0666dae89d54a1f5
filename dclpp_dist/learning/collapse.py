"""Training collapse: the report's rule over a run's success curve and its optimiser health.

A run is *collapsed* from checkpoint k on when its evaluated success at k and at every later
checkpoint is more than `drop_points` (30) points below its best success before k; its *critic
froze* at the first checkpoint whose critic optimiser state holds a non-finite second moment
(Adam then divides by inf: the parameter never moves again). A run that `run.stop_on_nonfinite`
stopped (a non-finite loss, gradient or optimiser state; the run log's "failed" event) collapsed
at the env steps of that stop, whether or not a checkpoint was evaluated before it. Pure: lists
in, a verdict out.

    verdict = collapse_verdict([(10_000, 48.0), (20_000, 12.0), (30_000, 0.0)],
                               {10_000: {"critic_optim_nonfinite": 1.0}})
    verdict.collapsed_at_env_steps   # 20000: 12 and 0 are both > 30 points below 48
    verdict.critic_frozen_at_env_steps   # 10000
"""

from __future__ import annotations

import math
from dataclasses import dataclass

DROP_POINTS = 30.0
"""A fall of more than this many success points from the best, kept to the end, is a collapse."""


@dataclass(frozen=True)
class CollapseVerdict:
    collapsed_at_env_steps: int | None
    """First checkpoint of the collapsed tail, None when the run did not collapse."""
    best_success: float | None
    """Best success (%) before the collapse (over the whole curve when there was none)."""
    critic_frozen_at_env_steps: int | None
    """First checkpoint whose critic optimiser state was non-finite, None if never."""
    checkpoints_collapsed: int
    """How many evaluated checkpoints the collapsed tail spans."""
    stopped_non_finite_at_env_steps: int | None = None
    """Env steps at which `run.stop_on_nonfinite` stopped the run, None if it did not."""
    stop_reason: str | None = None
    """That stop's one line (`training stopped: non-finite ...`)."""

    @property
    def collapsed(self) -> bool:
        return (
            self.collapsed_at_env_steps is not None
            or self.critic_frozen_at_env_steps is not None
            or self.stopped_non_finite_at_env_steps is not None
        )

    def describe(self) -> str:
        """A short phrase for the report ('' when the run is healthy)."""
        parts = []
        if self.collapsed_at_env_steps is not None:
            parts.append(
                f"collapsed at {self.collapsed_at_env_steps:,} env steps (success fell "
                f"> {DROP_POINTS:.0f} points below its best {self.best_success:.0f} % "
                f"and stayed there for {self.checkpoints_collapsed} checkpoint(s))"
            )
        if self.critic_frozen_at_env_steps is not None:
            parts.append(
                f"critic optimiser state non-finite (frozen) from "
                f"{self.critic_frozen_at_env_steps:,} env steps"
            )
        if self.stopped_non_finite_at_env_steps is not None:
            parts.append(
                f"stopped non-finite at {self.stopped_non_finite_at_env_steps:,} env "
                f'steps ("{self.stop_reason}")'
            )
        return "; ".join(parts)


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
    # Scan from the end: the collapsed tail is the longest suffix every point of which lies more
    # than `drop_points` below the best success before that suffix.
    for start in range(1, len(points)):
        best = max(s for _, s in points[:start])
        if all(best - s > drop_points for _, s in points[start:]):
            collapsed_at, best_before = points[start][0], best
            break
    frozen_at = None
    for steps in sorted(health or {}):
        value = (health or {})[steps].get("critic_optim_nonfinite", 0.0)
        if value is None or not math.isfinite(value) or value > 0:
            frozen_at = steps
            break
    best_any = max((s for _, s in points), default=None)
    n_tail = sum(1 for steps, _ in points if collapsed_at is not None and steps >= collapsed_at)
    return CollapseVerdict(
        collapsed_at_env_steps=collapsed_at,
        best_success=best_before if collapsed_at is not None else best_any,
        critic_frozen_at_env_steps=frozen_at,
        checkpoints_collapsed=n_tail,
        stopped_non_finite_at_env_steps=(
            None if stopped_non_finite is None else int(stopped_non_finite[0])
        ),
        stop_reason=None if stopped_non_finite is None else stopped_non_finite[1],
    )
