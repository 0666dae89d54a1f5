"""The paper's results from evaluated runs: success curves (Fig. 2) and Table I, over all seeds.

Each run directory contributes its `checkpoints/*.eval.json`; the variant and seed come from the
files' meta, not from the directory name. A run's "final" result is its evaluated checkpoint with
the most env steps. Every run given enters the table: no seed is dropped or selected.

Outputs in `out_dir`: `success_curves.png`, `results.md` (Table I and final outcome rates) and
`results.csv` (one row per run and evaluated checkpoint, `RESULTS_COLUMNS`, the final ones flagged).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dclpp_dist.config import VARIANTS
from dclpp_dist.errors import UserError
from dclpp_dist.eval_results import list_eval_results, read_eval_results
from dclpp_dist.metrics import OUTCOMES, confidence_interval_95

VARIANT_LABELS = {"e3": "Range (E3)", "b0": "Clearance (B0)",
                  "b0_prec": "Power reciprocal (B0-Prec)", "f1": "Radial motion (F1)",
                  "g2": "Oracle motion (G2)"}
"""Table I's row names."""
RESULTS_COLUMNS = ("variant", "run_seed", "run_dir", "checkpoint", "env_steps", "n_tasks",
                   "success_rate", "collision_rate", "left_world_rate", "timeout_rate", "is_final")


@dataclass
class RunResults:
    """The evaluations of one run directory, oldest checkpoint first."""

    run_dir: Path
    variant: str
    run_seed: int
    evals: list[dict[str, Any]] = field(default_factory=list)

    @property
    def final(self) -> dict[str, Any]:
        return self.evals[-1]

    def success_curve(self) -> list[tuple[int, float]]:
        """[(env_steps, success %)] of every evaluated checkpoint."""
        return [(e["env_steps"], 100.0 * e["metrics"]["rates"]["success"]) for e in self.evals]


def load_run(run_dir: str | Path) -> RunResults:
    """The run's evaluations, or a UserError when it has none or they disagree on variant/seed."""
    d = Path(run_dir)
    if not d.is_dir():
        raise UserError(f"run directory not found: {d}")
    paths = list_eval_results(d)
    if not paths:
        raise UserError(f"{d}: no evaluation results; run `dclpp-dist evaluate {d}` first")
    evals = sorted((read_eval_results(p) for p in paths), key=lambda e: e["env_steps"])
    identities = {(e["variant"], e["run_seed"]) for e in evals}
    if len(identities) > 1:
        found = ", ".join(f"{v} seed {s}" for v, s in sorted(identities))
        raise UserError(f"{d}: evaluation results of different runs in one directory ({found})")
    steps = [e["env_steps"] for e in evals]
    if len(set(steps)) != len(steps):
        raise UserError(f"{d}: two evaluation results for the same env steps")
    variant, seed = identities.pop()
    return RunResults(run_dir=d, variant=variant, run_seed=seed, evals=evals)


def load_runs(run_dirs: list[str | Path]) -> list[RunResults]:
    """All runs, in variant order then seed; a UserError if two are the same variant and seed."""
    runs = [load_run(d) for d in run_dirs]
    seen: dict[tuple[str, int], Path] = {}
    for run in runs:
        key = (run.variant, run.run_seed)
        if key in seen:
            raise UserError(f"{seen[key]} and {run.run_dir} are both variant {run.variant} seed "
                            f"{run.run_seed}; give each run once")
        seen[key] = run.run_dir
    return sorted(runs, key=lambda r: (_variant_order(r.variant), r.run_seed))


def _variant_order(variant: str) -> tuple[int, str]:
    return (VARIANTS.index(variant) if variant in VARIANTS else len(VARIANTS), variant)


def _by_variant(runs: list[RunResults]) -> dict[str, list[RunResults]]:
    grouped: dict[str, list[RunResults]] = {}
    for run in runs:
        grouped.setdefault(run.variant, []).append(run)
    return grouped


def table_rows(runs: list[RunResults]) -> list[dict[str, Any]]:
    """One row per variant: {variant, label, seeds: {seed: final success %}, mean, ci_low,
    ci_high, n_seeds, final_env_steps: sorted distinct final env steps}."""
    rows = []
    for variant, group in _by_variant(runs).items():
        finals = {r.run_seed: 100.0 * r.final["metrics"]["rates"]["success"] for r in group}
        mean, low, high = confidence_interval_95(list(finals.values()))
        rows.append({"variant": variant, "label": VARIANT_LABELS.get(variant, variant),
                     "seeds": finals, "mean": mean, "ci_low": low, "ci_high": high,
                     "n_seeds": len(group),
                     "final_env_steps": sorted({r.final["env_steps"] for r in group})})
    return rows


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Table I in Markdown: a column per seed seen in any run ("—" where a variant lacks it)."""
    seeds = sorted({s for row in rows for s in row["seeds"]})
    head = ["Variant", *(f"Seed {s}" for s in seeds), "Mean", "95 % CI", "n seeds", "Env steps"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for row in rows:
        per_seed = [_pct(row["seeds"][s]) if s in row["seeds"] else "—" for s in seeds]
        ci = ("n/a" if row["ci_low"] is None
              else f"[{row['ci_low']:.1f}, {row['ci_high']:.1f}]")
        fs = row["final_env_steps"]
        steps = f"{fs[0]:,}" if len(fs) == 1 else f"{fs[0]:,}–{fs[-1]:,}"
        cells = [row["label"], *per_seed, _pct(row["mean"]), ci, str(row["n_seeds"]), steps]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def outcome_table(runs: list[RunResults]) -> str:
    """Final outcome rates (%) per variant, mean over its seeds, in Markdown."""
    head = ["Variant", *(o.replace("_", " ") for o in OUTCOMES), "n seeds"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|"]
    for variant, group in _by_variant(runs).items():
        means = [100.0 * sum(r.final["metrics"]["rates"][o] for r in group) / len(group)
                 for o in OUTCOMES]
        lines.append("| " + " | ".join([VARIANT_LABELS.get(variant, variant),
                                        *(f"{m:.1f}" for m in means), str(len(group))]) + " |")
    return "\n".join(lines) + "\n"


def results_markdown(runs: list[RunResults], table: str) -> str:
    n_tasks = sorted({r.final["n_tasks"] for r in runs})
    tasks = " or ".join(str(n) for n in n_tasks)
    return (
        "# Results\n\n"
        f"Success rate (%) at each run's final evaluated checkpoint on the fixed validation set "
        f"({tasks} tasks). Mean and 95 % confidence interval (Student's t over seeds) cover all "
        f"{len(runs)} runs given; none was dropped or selected. The interval is not clipped to "
        f"[0, 100]; with few seeds it is wide.\n\n"
        f"{table}\n"
        "## Final outcomes (% of tasks, mean over seeds)\n\n"
        "Each episode has exactly one outcome; precedence collision > left world > success > "
        "timeout.\n\n"
        f"{outcome_table(runs)}\n"
        "## Runs\n\n"
        + "".join(f"- {r.variant} seed {r.run_seed}: `{r.run_dir}` "
                  f"({len(r.evals)} checkpoints evaluated, final {r.final['checkpoint']})\n"
                  for r in runs)
    )


def write_results_csv(runs: list[RunResults], path: Path) -> None:
    with open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RESULTS_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for run in runs:
            for e in run.evals:
                rates = e["metrics"]["rates"]
                writer.writerow({
                    "variant": run.variant, "run_seed": run.run_seed, "run_dir": str(run.run_dir),
                    "checkpoint": e["checkpoint"], "env_steps": e["env_steps"],
                    "n_tasks": e["n_tasks"], **{f"{o}_rate": rates[o] for o in OUTCOMES},
                    "is_final": e is run.final})


def make_report(run_dirs: list[str | Path], out_dir: str | Path) -> dict[str, Any]:
    """Read the runs and write the three outputs; returns {table, png, markdown, csv, runs}."""
    from dclpp_dist.plots import plot_success_curves

    if not run_dirs:
        raise UserError("no run directories given")
    runs = load_runs(list(run_dirs))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    curves: dict[str, dict[int, list[tuple[int, float]]]] = {}
    for run in runs:
        curves.setdefault(run.variant, {})[run.run_seed] = run.success_curve()
    png = plot_success_curves(curves, out / "success_curves.png", labels=VARIANT_LABELS,
                              title="Offline success on the validation tasks")
    table = markdown_table(table_rows(runs))
    md = out / "results.md"
    md.write_text(results_markdown(runs, table), encoding="utf-8")
    csv_path = out / "results.csv"
    write_results_csv(runs, csv_path)
    return {"table": table, "png": png, "markdown": md, "csv": csv_path, "runs": runs}
