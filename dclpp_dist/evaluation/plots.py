"""Success-vs-environment-steps curves (the paper's Fig. 2) as a PNG, drawn headless.

One panel: per variant one colour, a thin line per seed and a thick line for the mean over that
variant's seeds. Points are connected without smoothing. The mean is drawn only at the env steps
that every seed of the variant has evaluated, so it never averages over a changing set of seeds.
"""

from __future__ import annotations

import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

Curve = Sequence[tuple[int, float]]
"""[(env_steps, success %), ...] of one run."""


def mean_curve(curves: Sequence[Curve]) -> list[tuple[int, float]]:
    """The pointwise mean of `curves` at the env steps that all of them contain."""
    if not curves:
        return []
    maps = [dict(c) for c in curves]
    common = sorted(set(maps[0]).intersection(*maps[1:]))
    return [(step, sum(m[step] for m in maps) / len(maps)) for step in common]


TITLE_WIDTH_CHARS = 72
"""The widest title line that fits the 8-inch figure at the default font: a longer scenario
name is wrapped rather than cut off at both edges."""


def wrapped_title(title: str, width: int = TITLE_WIDTH_CHARS) -> str:
    """`title` broken at spaces into lines of at most `width` characters where it can be."""
    return "\n".join(textwrap.wrap(title, width)) or title


def legend_label(name: str, n_seeds: int) -> str:
    """'E3 (1 seed)' or 'E3 (mean of 3 seeds)': one seed's line is no mean."""
    return f"{name} (1 seed)" if n_seeds == 1 else f"{name} (mean of {n_seeds} seeds)"


def plot_success_curves(
    curves: Mapping[str, Mapping[int, Curve]],
    path: str | Path,
    labels: Mapping[str, str] | None = None,
    title: str | None = None,
) -> Path:
    """Write the PNG of `curves` ({variant: {seed: [(env_steps, success %)]}}) to `path`.

    `labels` maps a variant to its legend name (default: the variant). Returns the path.
    """
    # The object-oriented API needs no pyplot, hence no GUI backend and no global figure state:
    # Figure.savefig renders a PNG with Agg whatever backend the caller's process has chosen.
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    labels = dict(labels or {})
    fig = Figure(figsize=(8.0, 5.0), dpi=150, layout="constrained")
    ax = fig.add_subplot()
    colours = [f"C{i}" for i in range(10)]
    for i, (variant, by_seed) in enumerate(curves.items()):
        colour = colours[i % len(colours)]
        runs = [sorted(by_seed[seed]) for seed in sorted(by_seed)]
        for run in runs:
            xs, ys = zip(*run) if run else ((), ())
            ax.plot(xs, ys, color=colour, linewidth=0.9, alpha=0.45, marker="o", markersize=2)
        mean = mean_curve(runs)
        if mean:
            xs, ys = zip(*mean)
            ax.plot(
                xs,
                ys,
                color=colour,
                linewidth=2.6,
                label=legend_label(labels.get(variant, variant), len(runs)),
            )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success on validation tasks (%)")
    ax.set_ylim(0, 100)
    ax.grid(True, alpha=0.3)
    if title:
        ax.set_title(wrapped_title(title))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:,.0f}"))
    if curves:
        ax.plot(
            [],
            [],
            color="grey",
            linewidth=0.9,
            alpha=0.6,
            marker="o",
            markersize=2,
            label="thin lines: one seed each",
        )
        ax.legend(loc="upper left", fontsize="small")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="png")
    return out
