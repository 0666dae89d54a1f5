"""The paper's results from evaluated runs: success curves (Fig. 2) and Table I, over all seeds,
with the statistics a reviewer asks for, one section per scenario.

Every run given enters the tables (`runs.py` reads them): no seed is dropped or selected. Table I
gives each run's final success with its Wilson 95 % interval on its tasks (the task count when
it is not the protocol's 100), the value across seeds (a t interval from 3 seeds on; with 1 or 2
seeds the values and their range only), and the mean of each run's last five evaluated
checkpoints beside the final one. Arms are compared task by task with E3 on the same seeds
(`paired.py`: exact McNemar per seed, bootstrap over tasks and seeds of the mean difference).
Runs of one arm trained both ways (`train --serial` and the distributed trainer) are two arms,
the distributed one named so, and so compared task by task (`runs.split_by_trainer`), and at
every checkpoint against the serial arm's seed-to-seed difference (`trainer_check.py`).
† marks only an outcome: success that fell more than 30 points below its best and stayed there
(`learning/collapse.py`); what happened inside the optimiser is listed apart, as diagnostics.

Outputs in `out_dir`: `success_curves.png` (the first scenario's; further scenarios get
`success_curves_<name>.png` for a shipped scenario, else `success_curves_scenario<k>.png`),
`results.md` and `results.csv` (one row per run and evaluated checkpoint, `RESULTS_COLUMNS`,
the final ones flagged).
"""

from __future__ import annotations

import csv
import functools
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.markdown import table as _table
from dclpp_dist.evaluation.metrics import OUTCOMES
from dclpp_dist.evaluation.paired import compare_arms
from dclpp_dist.evaluation.runs import (
    VARIANT_LABELS,
    RunResults,
    by_arm,
    by_scenario,
    load_runs,
    scenario_file_tag,
    scenario_key,
    scenario_label,
)
from dclpp_dist.evaluation.statistics import last_k_mean, seed_summary, wilson_interval
from dclpp_dist.evaluation.trainer_check import trainer_check_markdown, trainer_checks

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
    "scenario",
)
BASELINE_LABELS = {
    "pid_expert": "PID expert (no obstacle avoidance)",
    "privileged_avoider": "Privileged avoider (sees true obstacle states)",
    "random_actions": "Uniformly random actions",
    "standing_still": "Standing still",
}
LAST_K = 5
"""Checkpoints averaged in the 'last 5' column."""
PROTOCOL_TASKS = 100


def _success(e: dict[str, Any]) -> float:
    return 100.0 * e["metrics"]["rates"]["success"]


def _successes(e: dict[str, Any]) -> int:
    return int(round(e["metrics"]["rates"]["success"] * e["n_tasks"]))


def table_rows(runs: list[RunResults]) -> list[dict[str, Any]]:
    """One row per arm: {variant, arm, label, seeds: {seed: final success %}, tasks: {seed: n},
    wilson: {seed: (low %, high %)}, last5: {seed: (mean %, k)}, mean, ci_low, ci_high (None
    below 3 seeds), summary (statistics.SeedSummary), last5_mean, n_seeds (evaluated),
    final_env_steps, collapsed_seeds (the outcome flag), diagnosed_seeds, unevaluated_seeds}."""
    rows = []
    for arm, group in by_arm(runs).items():
        evaluated = [r for r in group if r.evaluated]
        finals = {r.run_seed: _success(r.final) for r in evaluated}
        summary = seed_summary(list(finals.values())) if finals else None
        last5 = {r.run_seed: last_k_mean(r.success_curve(), LAST_K) for r in evaluated}
        rows.append(
            {
                "variant": group[0].variant,
                "arm": arm,
                "label": group[0].label or VARIANT_LABELS.get(arm, arm),
                "seeds": finals,
                "tasks": {r.run_seed: r.final["n_tasks"] for r in evaluated},
                "wilson": {
                    r.run_seed: tuple(
                        100.0 * x for x in wilson_interval(_successes(r.final), r.final["n_tasks"])
                    )
                    for r in evaluated
                },
                "last5": last5,
                "summary": summary,
                "mean": summary.mean if summary else None,
                "ci_low": summary.low if summary else None,
                "ci_high": summary.high if summary else None,
                "last5_mean": (sum(m for m, _ in last5.values()) / len(last5) if last5 else None),
                "n_seeds": len(evaluated),
                "collapsed_seeds": sorted(r.run_seed for r in group if r.verdict.collapsed),
                "diagnosed_seeds": sorted(r.run_seed for r in group if r.verdict.diagnostics()),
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
        low, high = row["wilson"][seed]
        n = row["tasks"][seed]
        tasks = "" if n == PROTOCOL_TASKS else f", {n} tasks"
        return f"{row['seeds'][seed]:.1f} [{low:.1f}, {high:.1f}{tasks}]{mark}"
    return "no checkpoint" + mark if seed in set(row.get("unevaluated_seeds", ())) else "—"


def _last5_cell(row: dict[str, Any]) -> str:
    """The last-5 mean, saying how many checkpoints it averages where a run has fewer than 5."""
    counts = sorted({n for _, n in row["last5"].values()})
    if not counts or counts == [LAST_K]:
        return _pct(row["last5_mean"])
    span = f"{counts[0]}" if len(counts) == 1 else f"{counts[0]}–{counts[-1]}"
    return f"{_pct(row['last5_mean'])} (of {span})"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """Table I in Markdown: a column per seed seen in any run ("—" where an arm lacks it)."""
    seeds = sorted({s for row in rows for s in [*row["seeds"], *row.get("unevaluated_seeds", ())]})
    head = [
        "Arm",
        *(f"Seed {s}" for s in seeds),
        "Across seeds",
        "Last 5 (mean)",
        "n seeds",
        "Env steps",
    ]
    lines = []
    for row in rows:
        fs = row["final_env_steps"]
        steps = "—" if not fs else f"{fs[0]:,}" if len(fs) == 1 else f"{fs[0]:,}–{fs[-1]:,}"
        across = row["summary"].describe() if row["summary"] else "n/a"
        lines.append(
            [
                row["label"],
                *(_seed_cell(row, s) for s in seeds),
                across,
                _last5_cell(row),
                str(row["n_seeds"]),
                steps,
            ]
        )
    return _table(head, lines)


def _mean_over(group: list[RunResults], value: Callable[[dict[str, Any]], float]) -> float:
    return sum(value(r.final) for r in group) / len(group)


def _rate_pct(evaluation: dict[str, Any], outcome: str) -> float:
    return 100.0 * evaluation["metrics"]["rates"][outcome]


def outcome_table(runs: list[RunResults]) -> str:
    """Final outcome rates (%) per arm, mean over its seeds."""
    lines = [
        [
            g[0].label or arm,
            *(f"{_mean_over(g, functools.partial(_rate_pct, outcome=o)):.1f}" for o in OUTCOMES),
            str(len(g)),
        ]
        for arm, g in by_arm([r for r in runs if r.evaluated]).items()
    ]
    return _table(["Arm", *(o.replace("_", " ") for o in OUTCOMES), "n seeds"], lines)


def _speed_limits(metrics_list: list[dict[str, Any]]) -> list[str]:
    return sorted({k for m in metrics_list for k in m.get("by_speed_limit", {})}, key=float)


def speed_limit_table(runs: list[RunResults]) -> str:
    """Final success (%) per obstacle speed limit L, mean over each arm's seeds."""
    runs = [r for r in runs if r.evaluated]
    limits = _speed_limits([r.final["metrics"] for r in runs])
    lines = []
    for arm, group in by_arm(runs).items():
        cells = []
        for v in limits:
            vals = [
                100.0 * r.final["metrics"]["by_speed_limit"][v]["rates"]["success"]
                for r in group
                if v in r.final["metrics"].get("by_speed_limit", {})
            ]
            cells.append(f"{sum(vals) / len(vals):.1f}" if vals else "—")
        lines.append([group[0].label or arm, *cells, str(len(group))])
    return _table(["Arm", *(f"L = {v} m/s" for v in limits), "n seeds"], lines)


def checkpoint_table(runs: list[RunResults]) -> str:
    """Success (%) of every arm at every evaluated env-step count (mean over the seeds that have
    it, with their number), so that arms compare at the same checkpoints."""
    groups = by_arm([r for r in runs if r.evaluated])
    lines = []
    for n in sorted({e["env_steps"] for r in runs for e in r.evals}):
        cells = []
        for group in groups.values():
            vals = [_success(e) for r in group for e in r.evals if e["env_steps"] == n]
            cells.append(f"{sum(vals) / len(vals):.1f} ({len(vals)})" if vals else "—")
        lines.append([f"{n:,}", *cells])
    head = ["Env steps", *(g[0].label or arm for arm, g in groups.items())]
    return _table(head, lines, "|".join(["---:"] * len(head)))


def _reference_arms(runs: list[RunResults]) -> list[str]:
    return [arm for arm, g in by_arm(runs).items() if g[0].variant == "e3"]


def paired_table(runs: list[RunResults], reference: str = "e3") -> str:
    """Each arm against the `reference` arm on the same seed, over the checkpoints both
    evaluated: the mean success of each and their difference, in points. '' when nothing pairs."""
    evaluated = [r for r in runs if r.evaluated]
    refs = {r.run_seed: r for r in evaluated if r.arm == reference}
    lines = []
    for r in evaluated:
        ref = refs.get(r.run_seed)
        if r.arm == reference or ref is None:
            continue
        mine = dict(r.success_curve())
        theirs = dict(ref.success_curve())
        common = sorted(set(mine) & set(theirs))
        if not common:
            continue
        a = sum(mine[n] for n in common) / len(common)
        b = sum(theirs[n] for n in common) / len(common)
        wins = sum(1 for n in common if mine[n] > theirs[n])
        lines.append(
            [
                r.label,
                str(r.run_seed),
                f"{common[0]:,}–{common[-1]:,} ({len(common)})",
                f"{a:.1f}",
                f"{b:.1f}",
                f"{a - b:+.1f}",
                f"{wins} of {len(common)}",
            ]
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
    return _table(head, lines, "|".join([":---", "---:", ":---"] + ["---:"] * 4))


def per_task_table(runs: list[RunResults]) -> str:
    """Every arm against every E3 arm, task by task: exact McNemar per seed at the latest
    checkpoint both evaluated, and the bootstrap of the mean difference over tasks and seeds."""
    groups = by_arm([r for r in runs if r.evaluated])
    lines = []
    for ref in _reference_arms(runs):
        for arm, group in groups.items():
            if arm == ref:
                continue
            rows, overall = compare_arms(group, groups[ref])
            for p in rows:
                lines.append(
                    [
                        group[0].label,
                        groups[ref][0].label,
                        str(p.seed),
                        f"{p.env_steps:,}",
                        str(p.n_tasks),
                        f"{100.0 * p.a_successes / p.n_tasks:.1f}",
                        f"{100.0 * p.b_successes / p.n_tasks:.1f}",
                        str(p.only_a),
                        str(p.only_b),
                        f"{p.p_value:.3g}",
                        "",
                    ]
                )
            if overall is not None:
                lines.append(
                    [
                        group[0].label,
                        groups[ref][0].label,
                        f"all {overall.n_seeds}",
                        "",
                        str(overall.n_tasks),
                        "",
                        "",
                        "",
                        "",
                        "",
                        f"{overall.mean_diff_points:+.1f} "
                        f"[{overall.low_points:+.1f}, {overall.high_points:+.1f}]",
                    ]
                )
    if not lines:
        return ""
    head = [
        "Arm A",
        "Arm B",
        "Seed",
        "Checkpoint",
        "Tasks",
        "A success",
        "B success",
        "Only A",
        "Only B",
        "McNemar p",
        "A − B (points), 95 % bootstrap",
    ]
    return _table(head, lines, "|".join([":---", ":---"] + ["---:"] * 9))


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
    """Outcome rates (%), success with its Wilson interval, and success per L of each baseline."""
    limits = _speed_limits([b["metrics"] for b in baselines])
    lines = []
    for b in baselines:
        m = b["metrics"]
        n = int(b.get("n_tasks", m.get("n_tasks")))
        low, high = wilson_interval(int(round(m["rates"]["success"] * n)), n)
        per_l = [
            f"{100.0 * m['by_speed_limit'][v]['rates']['success']:.1f}"
            if v in m.get("by_speed_limit", {})
            else "—"
            for v in limits
        ]
        lines.append(
            [
                BASELINE_LABELS.get(b.get("agent"), str(b.get("agent"))),
                *(f"{100.0 * m['rates'][o]:.1f}" for o in OUTCOMES),
                f"[{100 * low:.1f}, {100 * high:.1f}]",
                *per_l,
                str(n),
            ]
        )
    head = [
        "Baseline",
        *(o.replace("_", " ") for o in OUTCOMES),
        "success 95 % (Wilson)",
        *(f"success L = {v}" for v in limits),
        "tasks",
    ]
    return _table(head, lines)


def _health_section(runs: list[RunResults]) -> str:
    collapsed = [r for r in runs if r.verdict.collapsed]
    diagnosed = [r for r in runs if r.verdict.diagnostics()]
    if not collapsed and not diagnosed:
        return ""
    out = ["### Training health\n\n"]
    if collapsed:
        out.append("Collapsed (†: success fell more than 30 points below its best and stayed):\n\n")
        out += [f"- {r.label} seed {r.run_seed}: {r.verdict.describe()}\n" for r in collapsed]
        out.append("\n")
    if diagnosed:
        out.append(
            "Diagnostics (inside the optimiser; not an outcome, a run that learned is "
            "not marked †):\n\n"
        )
        for r in diagnosed:
            out += [f"- {r.label} seed {r.run_seed}: {d}\n" for d in r.verdict.diagnostics()]
        out.append("\n")
    return "".join(out)


def scenario_section(
    runs: list[RunResults],
    baselines: Sequence[dict[str, Any]],
    density: dict | None,
    png_name: str,
) -> str:
    """Everything about one scenario's runs, in Markdown (Table I first)."""
    table = markdown_table(table_rows(runs))
    parts = [f"{table}\nCurves: `{png_name}`.\n\n"]
    if baselines:
        parts += ["### Baselines on the same tasks\n\n", baseline_table(list(baselines)), "\n"]
    if density is not None:
        parts.append(
            f"Obstacle density (initial layouts of {density['n_tasks']} validation tasks, "
            f"{density['n_obstacles']} obstacles in a {density['world_size_m']:g} m world): area "
            f"fraction {100 * density['area_fraction']:.1f} %, mean free path "
            f"{density['mean_free_path_m']:.1f} m (pi x free area / total obstacle perimeter).\n\n"
        )
    parts += [
        "### Final outcomes (% of tasks, mean over seeds)\n\n",
        "Each episode has exactly one outcome; precedence collision > left world > success > "
        "timeout.\n\n",
        f"{outcome_table(runs)}\n",
        "### Final success per obstacle speed limit L (%, mean over seeds)\n\n",
        f"{speed_limit_table(runs)}\n",
        "### Success at each checkpoint (%, mean over the seeds evaluated there, their number "
        "in brackets)\n\n",
        f"{checkpoint_table(runs)}\n",
    ]
    per_task = per_task_table(runs)
    if per_task:
        parts += [
            "### Task by task against E3\n\n"
            "Each seed's two runs at the latest checkpoint both evaluated, on the tasks both "
            "played. Only A / only B: tasks one arm solved and the other did not; McNemar p: "
            "exact two-sided test on those. The 'all' row: mean difference in success points "
            "and its 95 % percentile interval from 10,000 bootstrap resamples of seeds and, "
            "within each, of tasks.\n\n",
            f"{per_task}\n",
        ]
    for ref in _reference_arms(runs):
        paired = paired_table(runs, ref)
        if paired:
            parts += [
                f"### Mean over shared checkpoints against {by_arm(runs)[ref][0].label}\n\n"
                "One checkpoint is one draw of the tasks (±5 points of standard error near 50 % "
                "on 100 tasks); the mean over shared checkpoints is steadier.\n\n",
                f"{paired}\n",
            ]
    for check in trainer_checks(runs):
        parts += [
            f"### The distributed trainer against the serial one: {check.serial_label}, "
            f"seed {check.seed}\n\n"
            "Task by task at every checkpoint both evaluated. The yardstick is the serial arm's "
            "own seed-to-seed difference at the same checkpoints (`trainer_check.py` states the "
            "rule).\n\n",
            f"{trainer_check_markdown(check)}\n",
        ]
    parts.append(_health_section(runs))
    return "".join(parts)


INTRO = (
    "Success rate (%) on the fixed validation tasks at each run's final evaluated checkpoint, "
    "with its Wilson 95 % interval on that run's tasks (the task count when it is not "
    "{protocol}). 'Across seeds': the mean, with a Student's t 95 % interval from 3 seeds on; "
    "with 1 or 2 seeds the values' range instead (a t interval on one degree of freedom says "
    "nothing). 'Last 5': each run's mean over its last five evaluated checkpoints, averaged "
    "over seeds. Every run given is included ({covered}); none was dropped or selected. † marks "
    "an outcome only: success more than 30 points below its best, to the end.\n\n"
)


def results_markdown(
    runs: list[RunResults],
    baselines: Sequence[dict[str, Any]] = (),
    densities: dict[str, dict] | None = None,
    png_names: dict[str, str] | None = None,
) -> str:
    evaluated = [r for r in runs if r.evaluated]
    unevaluated = len(runs) - len(evaluated)
    covered = (
        f"all {len(runs)} runs"
        if not unevaluated
        else f"{len(evaluated)} evaluated runs of the {len(runs)} given; the {unevaluated} that "
        f'stopped before a first checkpoint ("no checkpoint") are in no mean'
    )
    parts = ["# Results\n\n", INTRO.format(protocol=PROTOCOL_TASKS, covered=covered)]
    for key, group in by_scenario(runs).items():
        mine = [b for b in baselines if scenario_key(b.get("scenario")) == key]
        parts.append(f"## On {scenario_label(key)}\n\n")
        parts.append(
            scenario_section(
                group,
                mine,
                (densities or {}).get(key),
                (png_names or {}).get(key, "success_curves.png"),
            )
        )
    parts.append(
        "## Runs\n\n"
        + "".join(
            f"- {r.label} seed {r.run_seed} ({scenario_label(r.scenario)}): `{r.run_dir}`, "
            f"{r.status} "
            + (
                f"({len(r.evals)} checkpoints evaluated, final {r.final['checkpoint']} on "
                f"{r.final['n_tasks']} tasks)\n"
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
                        "scenario": run.scenario,
                    }
                )


def make_report(
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    baseline_files: Sequence[str | Path] = (),
    density: Callable[[dict[str, Any]], dict] | None = None,
) -> dict[str, Any]:
    """Read the runs (and baseline documents) and write the three outputs; returns
    {table, png, markdown, csv, runs}. `density(stored scenario dict)`: the scenario's obstacle
    density (`sim.density.scenario_density`), optional. `table` is the first scenario's."""
    from dclpp_dist.evaluation.plots import plot_success_curves

    if not run_dirs:
        raise UserError("no run directories given")
    runs = load_runs(list(run_dirs))
    baselines = load_baselines(list(baseline_files))
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    scenarios = by_scenario(runs)
    png_names, pngs, densities = {}, [], {}
    for i, (key, group) in enumerate(scenarios.items()):
        png_names[key] = f"success_curves{scenario_file_tag(key, i)}.png"
        curves: dict[str, dict[int, list[tuple[int, float]]]] = {}
        labels = dict(VARIANT_LABELS)
        for run in group:
            if run.evaluated:
                curves.setdefault(run.arm, {})[run.run_seed] = run.success_curve()
            labels[run.arm] = run.label
        title = "Offline success on the validation tasks" + (
            "" if len(scenarios) == 1 else f" ({scenario_label(key)})"
        )
        pngs.append(plot_success_curves(curves, out / png_names[key], labels=labels, title=title))
        if density is not None:
            densities[key] = density(_stored_scenario(group[0]))
    md = out / "results.md"
    md.write_text(results_markdown(runs, baselines, densities, png_names), encoding="utf-8")
    csv_path = out / "results.csv"
    write_results_csv(runs, csv_path)
    tables = {key: markdown_table(table_rows(group)) for key, group in scenarios.items()}
    return {
        "table": next(iter(tables.values())),
        "tables": tables,
        "png": pngs[0],
        "pngs": pngs,
        "markdown": md,
        "csv": csv_path,
        "runs": runs,
    }


def _stored_scenario(run: RunResults) -> dict[str, Any]:
    try:
        return json.loads((run.run_dir / "config.json").read_text()).get("scenario") or {}
    except (OSError, ValueError):
        return {}
