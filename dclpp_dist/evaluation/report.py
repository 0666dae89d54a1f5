"""The paper's results from evaluated runs: success curves (Fig. 2) and Table I, over all seeds.

Each run directory contributes its `checkpoints/*.eval.json`; the variant and seed come from the
files' meta, not from the directory name. A run's "final" result is its evaluated checkpoint with
the most env steps. Every run given enters the table: no seed is dropped or selected. A run with
no evaluation but a session log (`run_log.jsonl`: it started, then stopped non-finite before its
first checkpoint) is reported too, its variant and seed read from its `config.json`: it has a
cell in Table I ("no checkpoint") but no success value, so it is not in any mean, and the text
says how many such runs there are.

Runs are grouped into *arms*: the variant plus any deliberate option that departs from the
paper (`DELIBERATE_OPTIONS`, read from the run's `config.json`), so that a stabilised B0 is a row
of its own next to the faithful one. Each run is checked for collapse (`collapse.py`) from its
success curve and the optimiser health saved beside its checkpoints. Baseline documents
(`evaluate --baseline NAME --out FILE`) and the scenario's obstacle density join the tables.

Outputs in `out_dir`: `success_curves.png`, `results.md` (Table I and final outcome rates) and
`results.csv` (one row per run and evaluated checkpoint, `RESULTS_COLUMNS`, the final ones flagged).
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dclpp_dist.config import VARIANTS, Config
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.eval_results import list_eval_results, read_eval_results
from dclpp_dist.evaluation.metrics import OUTCOMES, confidence_interval_95
from dclpp_dist.learning.collapse import CollapseVerdict, collapse_verdict
from dclpp_dist.runtime.run_log import logged_env_steps, non_finite_stop, read_run_log

VARIANT_LABELS = {
    "e3": "Range (E3)",
    "b0": "Clearance (B0)",
    "b0_prec": "Power reciprocal (B0-Prec)",
    "f1": "Radial motion (F1)",
    "g2": "Oracle motion (G2)",
}
"""Table I's row names."""
RESULTS_COLUMNS = (
    "variant",
    "run_seed",
    "run_dir",
    "checkpoint",
    "env_steps",
    "n_tasks",
    "success_rate",
    "collision_rate",
    "left_world_rate",
    "timeout_rate",
    "is_final",
    "arm",
    "collapsed",
)
DELIBERATE_OPTIONS = {
    ("model", "reciprocal_floor_m"): ("floor", "floor", " m"),
    ("sac", "critic_max_grad_norm"): ("gradclip", "critic grad-norm clip", ""),
}
"""Config fields that make a run an arm of its own when they differ from the default:
(key in the arm's name, words in its label, unit)."""
PROFILE_VALUES = {("model", "reciprocal_floor_m", 1e-8): ("paper-exact", "paper-exact ε = 1e-8")}
"""Values of a deliberate option that are a named profile (`config.PROFILES`): the arm is named
after the profile (key, label) instead of the bare value."""
BASELINE_LABELS = {
    "pid_expert": "PID expert (no obstacle avoidance)",
    "random_actions": "Uniformly random actions",
    "standing_still": "Standing still",
}
_HEALTH_NAME = re.compile(r"^step_(\d{9})\.health\.json$")


def run_arm(run_dir: Path, variant: str) -> tuple[str, str]:
    """(arm key, label) of a run: its variant plus each deliberate option that departs from the
    default, read from `<run_dir>/config.json` (the variant alone when there is none)."""
    try:
        stored = json.loads((Path(run_dir) / "config.json").read_text())
    except (OSError, ValueError):
        stored = {}
    default = Config().to_dict()
    key, label = variant, VARIANT_LABELS.get(variant, variant)
    for (section, name), (short, words, unit) in DELIBERATE_OPTIONS.items():
        value = stored.get(section, {}).get(name)
        if value is not None and value != default[section][name]:
            profile = PROFILE_VALUES.get((section, name, value))
            if profile is not None:
                key += f"+{profile[0]}"
                label += f", {profile[1]}"
            else:
                key += f"+{short}={value:g}"
                label += f", {words} {value:g}{unit}"
    return key, label


def read_health(run_dir: Path) -> dict[int, dict[str, float]]:
    """{env_steps: optimiser health} from `checkpoints/step_*.health.json` (empty when none)."""
    out: dict[int, dict[str, float]] = {}
    directory = Path(run_dir) / "checkpoints"
    if directory.is_dir():
        for p in directory.iterdir():
            m = _HEALTH_NAME.match(p.name)
            if m:
                try:
                    out[int(m.group(1))] = json.loads(p.read_text())
                except (OSError, ValueError):
                    continue
    return out


def run_target_env_steps(run_dir: Path) -> int | None:
    try:
        return int(json.loads((Path(run_dir) / "config.json").read_text())["run"]["env_steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


@dataclass
class RunResults:
    """The evaluations of one run directory, oldest checkpoint first."""

    run_dir: Path
    variant: str
    run_seed: int
    evals: list[dict[str, Any]] = field(default_factory=list)
    arm: str = ""
    label: str = ""
    target_env_steps: int | None = None
    health: dict[int, dict[str, float]] = field(default_factory=dict)
    non_finite_stop: tuple[int, str] | None = None
    """(env steps, reason) when `run.stop_on_nonfinite` ended the run (its run log says so)."""
    logged_env_steps: int | None = None
    """The most env steps its run log records (what a run without checkpoints reached)."""

    @property
    def verdict(self) -> CollapseVerdict:
        return collapse_verdict(
            self.success_curve(), self.health, stopped_non_finite=self.non_finite_stop
        )

    @property
    def evaluated(self) -> bool:
        return bool(self.evals)

    @property
    def status(self) -> str:
        """'finished', 'stopped at N of M env steps' when short of the target, 'stopped
        non-finite at N of M env steps' after a non-finite stop."""
        target = f" of {self.target_env_steps:,}" if self.target_env_steps is not None else ""
        if self.non_finite_stop is not None:
            where = (
                "before its first checkpoint"
                if not self.evals
                else f"newest evaluated checkpoint {self.final['env_steps']:,}"
            )
            return f"stopped non-finite at {self.non_finite_stop[0]:,}{target} env steps ({where})"
        if not self.evals:
            return (
                f"stopped at {self.logged_env_steps or 0:,}{target} env steps, before its "
                f"first checkpoint"
            )
        final = self.final["env_steps"]
        if self.target_env_steps is None or final >= self.target_env_steps:
            return "finished"
        return f"stopped at {final:,}{target} env steps"

    @property
    def final(self) -> dict[str, Any] | None:
        """The evaluation with the most env steps, None for a run without evaluations."""
        return self.evals[-1] if self.evals else None

    def success_curve(self) -> list[tuple[int, float]]:
        """[(env_steps, success %)] of every evaluated checkpoint."""
        return [(e["env_steps"], 100.0 * e["metrics"]["rates"]["success"]) for e in self.evals]


def load_run(run_dir: str | Path) -> RunResults:
    """The run's evaluations, or a UserError when they disagree on variant/seed or when it has
    none and is not a run that stopped before its first checkpoint (`_load_unevaluated`)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise UserError(f"run directory not found: {d}")
    paths = list_eval_results(d)
    log = read_run_log(d)
    if not paths:
        return _load_unevaluated(d, log)
    evals = sorted((read_eval_results(p) for p in paths), key=lambda e: e["env_steps"])
    identities = {(e["variant"], e["run_seed"]) for e in evals}
    if len(identities) > 1:
        found = ", ".join(f"{v} seed {s}" for v, s in sorted(identities))
        raise UserError(f"{d}: evaluation results of different runs in one directory ({found})")
    steps = [e["env_steps"] for e in evals]
    if len(set(steps)) != len(steps):
        raise UserError(f"{d}: two evaluation results for the same env steps")
    variant, seed = identities.pop()
    arm, label = run_arm(d, variant)
    return RunResults(
        run_dir=d,
        variant=variant,
        run_seed=seed,
        evals=evals,
        arm=arm,
        label=label,
        target_env_steps=run_target_env_steps(d),
        health=read_health(d),
        non_finite_stop=non_finite_stop(log),
        logged_env_steps=logged_env_steps(log),
    )


def _load_unevaluated(d: Path, log: list[dict[str, Any]]) -> RunResults:
    """A run without evaluations: reported only when its run log shows that it started and it
    has no checkpoint of the evaluation grid (`run.checkpoint_every_env_steps`) to evaluate: it
    stopped, or was stopped, before its first one. A final checkpoint that a stop wrote off the
    grid is not a point of the curve, so it does not count."""
    try:
        stored = json.loads((d / "config.json").read_text())
    except (OSError, ValueError):
        stored = None
    # Imported here: checkpoint.py brings torch, which the rest of the report never needs.
    from dclpp_dist.learning.checkpoint import checkpoint_steps, list_checkpoints

    every = _checkpoint_every(stored)
    if not log or any(checkpoint_steps(p) % every == 0 for p in list_checkpoints(d)):
        raise UserError(f"{d}: no evaluation results; run `dclpp-dist evaluate {d}` first")
    try:
        variant, seed = str(stored["observation"]["variant"]), int(stored["run"]["seed"])
    except (KeyError, TypeError, ValueError):
        raise UserError(
            f"{d}: no evaluation results and no readable config.json to say which "
            f"variant and seed it ran"
        ) from None
    arm, label = run_arm(d, variant)
    return RunResults(
        run_dir=d,
        variant=variant,
        run_seed=seed,
        evals=[],
        arm=arm,
        label=label,
        target_env_steps=run_target_env_steps(d),
        health=read_health(d),
        non_finite_stop=non_finite_stop(log),
        logged_env_steps=logged_env_steps(log),
    )


def _checkpoint_every(stored: Any) -> int:
    """The run's checkpoint grid [env steps], from its stored config (else the default)."""
    try:
        every = int(stored["run"]["checkpoint_every_env_steps"])
    except (KeyError, TypeError, ValueError):
        every = Config().run.checkpoint_every_env_steps
    return max(every, 1)


def load_runs(run_dirs: list[str | Path]) -> list[RunResults]:
    """All runs, in variant order, arm, then seed; a UserError if two are the same arm and seed."""
    runs = [load_run(d) for d in run_dirs]
    seen: dict[tuple[str, int], Path] = {}
    for run in runs:
        key = (run.arm, run.run_seed)
        if key in seen:
            raise UserError(
                f"{seen[key]} and {run.run_dir} are both {run.label} seed "
                f"{run.run_seed}; give each run once"
            )
        seen[key] = run.run_dir
    return sorted(runs, key=lambda r: (_variant_order(r.variant), r.arm, r.run_seed))


def _variant_order(variant: str) -> tuple[int, str]:
    return (VARIANTS.index(variant) if variant in VARIANTS else len(VARIANTS), variant)


def _by_variant(runs: list[RunResults]) -> dict[str, list[RunResults]]:
    """Runs grouped by arm (the variant plus deliberate options), in `load_runs` order."""
    grouped: dict[str, list[RunResults]] = {}
    for run in runs:
        grouped.setdefault(run.arm or run.variant, []).append(run)
    return grouped


def table_rows(runs: list[RunResults]) -> list[dict[str, Any]]:
    """One row per variant: {variant, label, seeds: {seed: final success %}, mean, ci_low,
    ci_high, n_seeds (evaluated), final_env_steps: sorted distinct final env steps,
    collapsed_seeds, unevaluated_seeds: seeds without any evaluation (in no mean)}."""
    rows = []
    for arm, group in _by_variant(runs).items():
        evaluated = [r for r in group if r.evaluated]
        finals = {r.run_seed: 100.0 * r.final["metrics"]["rates"]["success"] for r in evaluated}
        mean, low, high = (
            confidence_interval_95(list(finals.values())) if finals else (None, None, None)
        )
        rows.append(
            {
                "variant": group[0].variant,
                "arm": arm,
                "label": group[0].label or VARIANT_LABELS.get(arm, arm),
                "seeds": finals,
                "mean": mean,
                "ci_low": low,
                "ci_high": high,
                "n_seeds": len(evaluated),
                "collapsed_seeds": sorted(r.run_seed for r in group if r.verdict.collapsed),
                "unevaluated_seeds": sorted(r.run_seed for r in group if not r.evaluated),
                "final_env_steps": sorted({r.final["env_steps"] for r in evaluated}),
            }
        )
    return rows


def _pct(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f}"


def _seed_cell(row: dict[str, Any], seed: int) -> str:
    mark = " †" if seed in set(row.get("collapsed_seeds", ())) else ""
    if seed in row["seeds"]:
        return _pct(row["seeds"][seed]) + mark
    return "no checkpoint" + mark if seed in set(row.get("unevaluated_seeds", ())) else "—"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Table I in Markdown: a column per seed seen in any run ("—" where a variant lacks it)."""
    seeds = sorted({s for row in rows for s in [*row["seeds"], *row.get("unevaluated_seeds", ())]})
    head = ["Variant", *(f"Seed {s}" for s in seeds), "Mean", "95 % CI", "n seeds", "Env steps"]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for row in rows:
        per_seed = [_seed_cell(row, s) for s in seeds]
        ci = "n/a" if row["ci_low"] is None else f"[{row['ci_low']:.1f}, {row['ci_high']:.1f}]"
        fs = row["final_env_steps"]
        steps = "—" if not fs else f"{fs[0]:,}" if len(fs) == 1 else f"{fs[0]:,}–{fs[-1]:,}"
        cells = [row["label"], *per_seed, _pct(row["mean"]), ci, str(row["n_seeds"]), steps]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def outcome_table(runs: list[RunResults]) -> str:
    """Final outcome rates (%) per variant, mean over its seeds, in Markdown."""
    head = ["Variant", *(o.replace("_", " ") for o in OUTCOMES), "n seeds"]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for arm, group in _by_variant([r for r in runs if r.evaluated]).items():
        means = [
            100.0 * sum(r.final["metrics"]["rates"][o] for r in group) / len(group)
            for o in OUTCOMES
        ]
        lines.append(
            "| "
            + " | ".join(
                [
                    group[0].label or VARIANT_LABELS.get(arm, arm),
                    *(f"{m:.1f}" for m in means),
                    str(len(group)),
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def _speed_limits(metrics_list: list[dict[str, Any]]) -> list[str]:
    return sorted({k for m in metrics_list for k in m.get("by_speed_limit", {})}, key=float)


def speed_limit_table(runs: list[RunResults]) -> str:
    """Final success (%) per obstacle speed limit L, mean over each arm's seeds, in Markdown."""
    runs = [r for r in runs if r.evaluated]
    limits = _speed_limits([r.final["metrics"] for r in runs])
    head = ["Arm", *(f"L = {v} m/s" for v in limits), "n seeds"]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for arm, group in _by_variant(runs).items():
        cells = []
        for v in limits:
            vals = [
                100.0 * r.final["metrics"]["by_speed_limit"][v]["rates"]["success"]
                for r in group
                if v in r.final["metrics"].get("by_speed_limit", {})
            ]
            cells.append(f"{sum(vals) / len(vals):.1f}" if vals else "—")
        lines.append("| " + " | ".join([group[0].label or arm, *cells, str(len(group))]) + " |")
    return "\n".join(lines) + "\n"


def checkpoint_table(runs: list[RunResults]) -> str:
    """Success (%) of every arm at every evaluated env-step count (mean over the seeds that have
    it, with their number), so that arms compare at the same checkpoints."""
    groups = _by_variant([r for r in runs if r.evaluated])
    steps = sorted({e["env_steps"] for r in runs for e in r.evals})
    head = ["Env steps", *(g[0].label or arm for arm, g in groups.items())]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---:"] * len(head)) + "|"]
    for n in steps:
        cells = []
        for group in groups.values():
            vals = [
                100.0 * e["metrics"]["rates"]["success"]
                for r in group
                for e in r.evals
                if e["env_steps"] == n
            ]
            cells.append(f"{sum(vals) / len(vals):.1f} ({len(vals)})" if vals else "—")
        lines.append("| " + " | ".join([f"{n:,}", *cells]) + " |")
    return "\n".join(lines) + "\n"


def paired_table(runs: list[RunResults], reference: str = "e3") -> str:
    """Each arm against the `reference` arm (E3) on the same seed, over the checkpoints both
    evaluated: the mean success of each and their difference, in points. A single checkpoint
    is one draw of 100 tasks (a standard error of about 5 points near 50 %); the mean over
    shared checkpoints is the steadier comparison at equal steps. '' when nothing pairs."""
    evaluated = [r for r in runs if r.evaluated]
    refs = {r.run_seed: r for r in evaluated if r.arm == reference}
    lines = []
    for r in evaluated:
        ref = refs.get(r.run_seed)
        if r.arm == reference or ref is None:
            continue
        mine = {e["env_steps"]: 100.0 * e["metrics"]["rates"]["success"] for e in r.evals}
        theirs = {e["env_steps"]: 100.0 * e["metrics"]["rates"]["success"] for e in ref.evals}
        common = sorted(set(mine) & set(theirs))
        if not common:
            continue
        a = sum(mine[n] for n in common) / len(common)
        b = sum(theirs[n] for n in common) / len(common)
        wins = sum(1 for n in common if mine[n] > theirs[n])
        lines.append(
            f"| {r.label} | {r.run_seed} | {common[0]:,}–{common[-1]:,} ({len(common)}) "
            f"| {a:.1f} | {b:.1f} | {a - b:+.1f} | {wins} of {len(common)} |"
        )
    if not lines:
        return ""
    ref_label = next(iter(refs.values())).label
    head = [
        "Arm",
        "Seed",
        "Shared checkpoints",
        "Arm: mean success",
        f"{ref_label}: mean success",
        "Difference (points)",
        "Checkpoints where the arm is higher",
    ]
    return (
        "\n".join(
            [
                "| " + " | ".join(head) + " |",
                "|" + "|".join([":---", "---:", ":---"] + ["---:"] * 4) + "|",
                *lines,
            ]
        )
        + "\n"
    )


def load_baselines(paths: list[str | Path]) -> list[dict[str, Any]]:
    """Baseline result documents (`evaluate --baseline NAME --out FILE`); UserError if unreadable."""
    docs = []
    for p in paths:
        try:
            doc = json.loads(Path(p).read_text())
            doc["metrics"]["rates"]["success"]
        except (OSError, ValueError, KeyError, TypeError):
            raise UserError(
                f"--baselines {p}: not a baseline result document (write one with "
                f"`dclpp-dist evaluate --baseline NAME --out FILE`)"
            ) from None
        docs.append(doc)
    return docs


def baseline_table(baselines: list[dict[str, Any]]) -> str:
    """Outcome rates (%) and success per L of each baseline, in Markdown."""
    limits = _speed_limits([b["metrics"] for b in baselines])
    head = [
        "Baseline",
        *(o.replace("_", " ") for o in OUTCOMES),
        *(f"success L = {v}" for v in limits),
        "tasks",
    ]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join([":---"] + ["---:"] * (len(head) - 1)) + "|",
    ]
    for b in baselines:
        m = b["metrics"]
        per_l = [
            f"{100.0 * m['by_speed_limit'][v]['rates']['success']:.1f}"
            if v in m.get("by_speed_limit", {})
            else "—"
            for v in limits
        ]
        lines.append(
            "| "
            + " | ".join(
                [
                    BASELINE_LABELS.get(b.get("agent"), str(b.get("agent"))),
                    *(f"{100.0 * m['rates'][o]:.1f}" for o in OUTCOMES),
                    *per_l,
                    str(b.get("n_tasks", m.get("n_tasks"))),
                ]
            )
            + " |"
        )
    return "\n".join(lines) + "\n"


def results_markdown(
    runs: list[RunResults],
    table: str,
    baselines: list[dict[str, Any]] = (),
    density: dict[str, float] | None = None,
) -> str:
    evaluated = [r for r in runs if r.evaluated]
    n_tasks = sorted({r.final["n_tasks"] for r in evaluated})
    tasks = f" ({' or '.join(str(n) for n in n_tasks)} tasks)" if n_tasks else ""
    collapsed = [r for r in runs if r.verdict.collapsed]
    unevaluated = len(runs) - len(evaluated)
    covered = (
        f"all {len(runs)} runs given"
        if not unevaluated
        else f"all {len(evaluated)} evaluated runs of the {len(runs)} given; the "
        f'{unevaluated} that stopped before a first checkpoint ("no checkpoint") '
        f"have no success value and are in no mean"
    )
    parts = [
        "# Results\n\n",
        f"Success rate (%) at each run's final evaluated checkpoint on the fixed validation set"
        f"{tasks}. Mean and 95 % confidence interval (Student's t over seeds) cover "
        f"{covered}; none was dropped or selected. The interval is not clipped to "
        f"[0, 100]; with few seeds it is wide. † marks a run the collapse rule flags (success "
        f"more than 30 points below its best to the end, a non-finite critic optimiser "
        f"state, or a stop on a non-finite value).\n\n",
        f"{table}\n",
    ]
    if baselines:
        parts += ["## Baselines on the same tasks\n\n", baseline_table(list(baselines)), "\n"]
    if density is not None:
        parts.append(
            f"Scenario obstacle density (initial layouts of {density['n_tasks']} validation "
            f"tasks, {density['n_obstacles']} obstacles in a {density['world_size_m']:g} m "
            f"world): area fraction {100 * density['area_fraction']:.1f} %, mean free path "
            f"{density['mean_free_path_m']:.1f} m (pi x free area / total obstacle perimeter)."
            f"\n\n"
        )
    parts += [
        "## Final outcomes (% of tasks, mean over seeds)\n\n",
        "Each episode has exactly one outcome; precedence collision > left world > success > "
        "timeout.\n\n",
        f"{outcome_table(runs)}\n",
        "## Final success per obstacle speed limit L (%, mean over seeds)\n\n",
        f"{speed_limit_table(runs)}\n",
        "## Success at each checkpoint (%, mean over the seeds evaluated there, their number in "
        "brackets)\n\n",
        f"{checkpoint_table(runs)}\n",
    ]
    paired = paired_table(runs)
    if paired:
        parts += [
            "## Against E3 on the same seed, at the same checkpoints\n\n"
            "Mean success over the checkpoints both runs evaluated (one checkpoint is one "
            "draw of the tasks, ±5 points of standard error near 50 % on 100 tasks).\n\n",
            f"{paired}\n",
        ]
    if collapsed:
        parts.append(
            "## Collapsed runs\n\n"
            + "".join(f"- {r.label} seed {r.run_seed}: {r.verdict.describe()}\n" for r in collapsed)
            + "\n"
        )
    parts.append(
        "## Runs\n\n"
        + "".join(
            f"- {r.label} seed {r.run_seed}: `{r.run_dir}`, {r.status} "
            + (
                f"({len(r.evals)} checkpoints evaluated, final {r.final['checkpoint']})\n"
                if r.evaluated
                else "(no checkpoint, nothing evaluated)\n"
            )
            for r in runs
        )
    )
    return "".join(parts)


def write_results_csv(runs: list[RunResults], path: Path) -> None:
    with open(path, "w", encoding="utf-8", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=RESULTS_COLUMNS, lineterminator="\n")
        writer.writeheader()
        for run in runs:
            for e in run.evals:
                rates = e["metrics"]["rates"]
                writer.writerow(
                    {
                        "variant": run.variant,
                        "run_seed": run.run_seed,
                        "run_dir": str(run.run_dir),
                        "checkpoint": e["checkpoint"],
                        "env_steps": e["env_steps"],
                        "n_tasks": e["n_tasks"],
                        **{f"{o}_rate": rates[o] for o in OUTCOMES},
                        "is_final": e is run.final,
                        "arm": run.arm,
                        "collapsed": run.verdict.collapsed,
                    }
                )


def make_report(
    run_dirs: list[str | Path],
    out_dir: str | Path,
    baseline_files: list[str | Path] = (),
    density: dict[str, float] | None = None,
) -> dict[str, Any]:
    """Read the runs (and baseline documents) and write the three outputs; returns
    {table, png, markdown, csv, runs}. `density`: `density.scenario_density(...)`, optional."""
    from dclpp_dist.evaluation.plots import plot_success_curves

    if not run_dirs:
        raise UserError("no run directories given")
    runs = load_runs(list(run_dirs))
    baselines = load_baselines(list(baseline_files))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    curves: dict[str, dict[int, list[tuple[int, float]]]] = {}
    labels = dict(VARIANT_LABELS)
    for run in runs:
        if run.evaluated:
            curves.setdefault(run.arm, {})[run.run_seed] = run.success_curve()
        labels[run.arm] = run.label
    png = plot_success_curves(
        curves,
        out / "success_curves.png",
        labels=labels,
        title="Offline success on the validation tasks",
    )
    table = markdown_table(table_rows(runs))
    md = out / "results.md"
    md.write_text(results_markdown(runs, table, baselines, density), encoding="utf-8")
    csv_path = out / "results.csv"
    write_results_csv(runs, csv_path)
    return {"table": table, "png": png, "markdown": md, "csv": csv_path, "runs": runs}
