"""Evaluated runs as the report reads them: one `RunResults` per run directory.

Each run directory contributes its `checkpoints/*.eval*.json`; the variant and seed come from the
files' meta, not from the directory name. Where a checkpoint was evaluated more than once (the
protocol's 100 tasks and a quick look on 10), the evaluation on the most tasks is the one used.
A run's "final" result is its evaluated checkpoint with the most env steps. A run with no
evaluation but a session log (it started, then stopped before its first checkpoint) is kept
too, its variant and seed read from its `config.json`: it has a cell in Table I but no success
value. A run that has checkpoints but no evaluation is a UserError that says to evaluate it.

Runs are grouped into *arms*: the variant plus any deliberate option that departs from the
default config (`DELIBERATE_OPTIONS`; values that are a named profile take its name, e.g.
"paper-exact" for eq. 5's epsilon = 1e-8), and into *scenarios* (the stored `scenario` section:
"paper" when it is the paper's, else the keys that differ), so that no table pools runs of
different scenarios.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dclpp_dist.config import VARIANTS, Config
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.eval_results import list_eval_results, read_eval_results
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
DELIBERATE_OPTIONS = {
    ("model", "reciprocal_floor_m"): ("floor", "floor", " m"),
    ("sac", "critic_max_grad_norm"): ("gradclip", "critic grad-norm clip", ""),
}
"""Config fields that make a run an arm of its own when they differ from the default:
(key in the arm's name, words in its label, unit)."""
PROFILE_VALUES = {("model", "reciprocal_floor_m", 1e-8): ("paper-exact", "paper-exact ε = 1e-8")}
"""Values of a deliberate option that are a named profile (`config.PROFILES`): the arm is named
after the profile (key, label) instead of the bare value."""
PAPER_SCENARIO = "paper"
"""Scenario key of runs on the paper's scenario (the default `ScenarioConfig`)."""
_HEALTH_NAME = re.compile(r"^step_(\d{9})\.health\.json$")


def _stored_config(run_dir: Path) -> dict[str, Any]:
    try:
        stored = json.loads((Path(run_dir) / "config.json").read_text())
    except (OSError, ValueError):
        return {}
    return stored if isinstance(stored, dict) else {}


def run_arm(run_dir: Path, variant: str) -> tuple[str, str]:
    """(arm key, label) of a run: its variant plus each deliberate option that departs from the
    default, read from `<run_dir>/config.json` (the variant alone when there is none)."""
    return arm_of_config(_stored_config(run_dir), variant)


def arm_of_config(stored: dict[str, Any], variant: str) -> tuple[str, str]:
    """(arm key, label) of a stored config dict (`Config.to_dict()`), as `run_arm`."""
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


def scenario_key(scenario: dict[str, Any] | None) -> str:
    """'paper' for the paper's scenario (or none recorded), else 'n_obstacles=40, ...': the keys
    whose values differ from it, sorted."""
    if not scenario:
        return PAPER_SCENARIO
    default = Config().to_dict()["scenario"]
    diffs = []
    for name in sorted(scenario):
        value, ref = scenario[name], default.get(name)
        if isinstance(ref, (list, tuple)):
            value, ref = list(value), list(ref)
        if value != ref:
            diffs.append(f"{name}={value:g}" if isinstance(value, float) else f"{name}={value}")
    return ", ".join(diffs) or PAPER_SCENARIO


NAMED_SCENARIOS = {"min_start_goal_distance_m=8": ("dense", "configs/scenario_dense.yaml")}
"""Scenario keys of the scenarios shipped in configs/: key -> (name, file). A test loads each file
and checks that it still gives its key, so an edited file cannot leave a stale name here."""


def scenario_label(key: str) -> str:
    """'the paper's scenario', 'the dense scenario (configs/scenario_dense.yaml: ...)' for a
    shipped one, else 'scenario with <key>'."""
    if key == PAPER_SCENARIO:
        return "the paper's scenario"
    if key in NAMED_SCENARIOS:
        name, path = NAMED_SCENARIOS[key]
        return f"the {name} scenario ({path}: {key})"
    return f"scenario with {key}"


def scenario_file_tag(key: str, index: int) -> str:
    """Suffix of a scenario's output files: '' for the first, the shipped scenario's name, else
    'scenario<index + 1>' (keys hold characters no file name should)."""
    if index == 0:
        return ""
    return f"_{NAMED_SCENARIOS[key][0]}" if key in NAMED_SCENARIOS else f"_scenario{index + 1}"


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


@dataclass
class RunResults:
    """The evaluations of one run directory, oldest checkpoint first."""

    run_dir: Path
    variant: str
    run_seed: int
    evals: list[dict[str, Any]] = field(default_factory=list)
    arm: str = ""
    label: str = ""
    scenario: str = PAPER_SCENARIO
    target_env_steps: int | None = None
    health: dict[int, dict[str, float]] = field(default_factory=dict)
    non_finite_stop: tuple[int, str] | None = None
    """(env steps, reason) when `run.stop_on_nonfinite` ended the run (its run log says so)."""
    logged_env_steps: int | None = None
    """The most env steps its run log records (what a run without checkpoints reached)."""
    trainer: str = "serial"
    """'distributed' when a session of it ran the learner process (`train`, `learner`), else
    'serial' (`train --serial`, or no run log)."""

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
        """'finished', 'stopped at N of M env steps' when short of the target (', evaluated to
        K' when its run log went further than its evaluations), 'trained to N of M env steps,
        evaluated to K' when only the evaluations are short, 'stopped non-finite at N of M env
        steps' after a non-finite stop."""
        target = f" of {self.target_env_steps:,}" if self.target_env_steps is not None else ""
        if self.non_finite_stop is not None:
            where = (
                "before its first checkpoint"
                if not self.evals
                else f"newest evaluated checkpoint {self.evals[-1]['env_steps']:,}"
            )
            return f"stopped non-finite at {self.non_finite_stop[0]:,}{target} env steps ({where})"
        if not self.evals:
            return (
                f"stopped at {self.logged_env_steps or 0:,}{target} env steps, before its "
                f"first checkpoint"
            )
        final = self.evals[-1]["env_steps"]
        if self.target_env_steps is None or final >= self.target_env_steps:
            return "finished"
        # The run log knows how far training went; the evaluations may lag behind it (a run
        # trained to the end whose last checkpoints wait for the evaluator is not "stopped").
        trained = max(final, self.logged_env_steps or 0)
        if trained >= self.target_env_steps:
            return f"trained to {trained:,}{target} env steps, evaluated to {final:,}"
        if trained > final:
            return f"stopped at {trained:,}{target} env steps, evaluated to {final:,}"
        return f"stopped at {final:,}{target} env steps"

    @property
    def final(self) -> dict[str, Any]:
        """The evaluation with the most env steps (a run without evaluations has none)."""
        if not self.evals:
            raise ValueError(f"{self.run_dir} has no evaluation")
        return self.evals[-1]

    def success_curve(self) -> list[tuple[int, float]]:
        """[(env_steps, success %)] of every evaluated checkpoint."""
        return [(e["env_steps"], 100.0 * e["metrics"]["rates"]["success"]) for e in self.evals]

    def evaluation_at(self, env_steps: int) -> dict[str, Any] | None:
        return next((e for e in self.evals if e["env_steps"] == env_steps), None)


def _largest_per_checkpoint(evals: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One evaluation per env-step count, the one on the most tasks, oldest first."""
    best: dict[int, dict[str, Any]] = {}
    for e in evals:
        kept = best.get(e["env_steps"])
        if kept is None or e["n_tasks"] > kept["n_tasks"]:
            best[e["env_steps"]] = e
    return [best[s] for s in sorted(best)]


def load_run(run_dir: str | Path) -> RunResults:
    """The run's evaluations, or a UserError when they disagree on variant/seed, or when it has
    none but has checkpoints (evaluate them first)."""
    d = Path(run_dir)
    if not d.is_dir():
        raise UserError(f"run directory not found: {d}")
    paths = list_eval_results(d)
    log = read_run_log(d)
    stored = _stored_config(d)
    if not paths:
        return _load_unevaluated(d, log, stored)
    evals = _largest_per_checkpoint([read_eval_results(p) for p in paths])
    identities = {(e["variant"], e["run_seed"]) for e in evals}
    if len(identities) > 1:
        found = ", ".join(f"{v} seed {s}" for v, s in sorted(identities))
        raise UserError(f"{d}: evaluation results of different runs in one directory ({found})")
    variant, seed = identities.pop()
    return _results(d, variant, seed, evals, log, stored)


def _results(d, variant, seed, evals, log, stored) -> RunResults:
    arm, label = arm_of_config(stored, variant)
    try:
        target = int(stored["run"]["env_steps"])
    except (KeyError, TypeError, ValueError):
        target = None
    return RunResults(
        run_dir=d,
        variant=variant,
        run_seed=seed,
        evals=evals,
        arm=arm,
        label=label,
        scenario=scenario_key(stored.get("scenario")),
        target_env_steps=target,
        health=read_health(d),
        non_finite_stop=non_finite_stop(log),
        logged_env_steps=logged_env_steps(log),
        trainer=trainer_of_log(log),
    )


def trainer_of_log(log: list[dict[str, Any]]) -> str:
    """'distributed' if any session started the learner process, else 'serial'."""
    modes = {e.get("mode") for e in log if e.get("event") == "start"}
    return "distributed" if "learner" in modes else "serial"


def split_by_trainer(runs: list[RunResults]) -> None:
    """Where one scenario's arm has runs of both trainers, its distributed runs become an arm of
    their own ('+distributed'), so that the serial and the distributed trainer of one seed are
    set side by side (curves, paired tests) instead of refused as the same run twice. An arm
    trained one way only keeps its name."""
    trainers: dict[tuple[str, str], set[str]] = {}
    for run in runs:
        trainers.setdefault((run.scenario, run.arm), set()).add(run.trainer)
    for run in runs:
        if len(trainers[(run.scenario, run.arm)]) > 1 and run.trainer == "distributed":
            run.arm += "+distributed"
            run.label += ", distributed trainer"


def _load_unevaluated(d: Path, log: list[dict[str, Any]], stored: dict[str, Any]) -> RunResults:
    """A run without evaluations: reported only when its run log shows that it started and it
    wrote no checkpoint at all (it stopped before its first one). Any checkpoint, even a stop's
    final one off the evaluation grid, can be evaluated: then the one line says to."""
    # Imported here: checkpoint.py brings torch, which the rest of the report never needs.
    from dclpp_dist.learning.checkpoint import list_checkpoints

    if list_checkpoints(d):
        raise UserError(
            f"{d}: has checkpoints but no evaluation results; run `dclpp-dist evaluate {d}` first"
        )
    if not log:
        inside = _run_dirs_inside(d)
        if inside:
            # `report results/`: a folder of runs, not a run. Name them rather than guess which
            # belong in one table (results/ holds restarts and superseded runs side by side).
            shown = " ".join(str(p) for p in inside[:4]) + (" ..." if len(inside) > 4 else "")
            raise UserError(
                f"{d}: a folder of {len(inside)} run directories, not a run; give the runs "
                f"to report, e.g. `dclpp-dist report {shown}`"
            )
        raise UserError(
            f"{d}: no evaluation results and no run log; is it a run directory? "
            f"(evaluate one with `dclpp-dist evaluate {d}`)"
        )
    try:
        variant, seed = str(stored["observation"]["variant"]), int(stored["run"]["seed"])
    except (KeyError, TypeError, ValueError):
        raise UserError(
            f"{d}: no evaluation results and no readable config.json to say which "
            f"variant and seed it ran"
        ) from None
    return _results(d, variant, seed, [], log, stored)


def _run_dirs_inside(d: Path) -> list[Path]:
    """The direct subfolders of `d` that look like runs (a config.json or a run log)."""
    if not d.is_dir():
        return []
    return sorted(
        p
        for p in d.iterdir()
        if p.is_dir() and ((p / "config.json").is_file() or (p / "run_log.jsonl").is_file())
    )


def load_runs(run_dirs: list[str | Path]) -> list[RunResults]:
    """All runs, in scenario, variant, arm, then seed order; a UserError if two are the same
    scenario, arm and seed, or if no run has an evaluation at all."""
    runs = [load_run(d) for d in run_dirs]
    split_by_trainer(runs)
    seen: dict[tuple[str, str, int], Path] = {}
    for run in runs:
        key = (run.scenario, run.arm, run.run_seed)
        if key in seen:
            raise UserError(
                f"{seen[key]} and {run.run_dir} are both {run.label} seed "
                f"{run.run_seed} on {scenario_label(run.scenario)}; give each run once"
            )
        seen[key] = run.run_dir
    if runs and not any(r.evaluated for r in runs):
        raise UserError(
            "none of the runs given has an evaluation (each stopped before its first "
            "checkpoint): there is nothing to plot or tabulate"
        )
    return sorted(
        runs,
        key=lambda r: (
            r.scenario != PAPER_SCENARIO,
            r.scenario,
            _variant_order(r.variant),
            r.arm,
            r.run_seed,
        ),
    )


def _variant_order(variant: str) -> tuple[int, str]:
    return (VARIANTS.index(variant) if variant in VARIANTS else len(VARIANTS), variant)


def by_arm(runs: list[RunResults]) -> dict[str, list[RunResults]]:
    """Runs grouped by arm (the variant plus deliberate options), in `load_runs` order."""
    grouped: dict[str, list[RunResults]] = {}
    for run in runs:
        grouped.setdefault(run.arm or run.variant, []).append(run)
    return grouped


def by_scenario(runs: list[RunResults]) -> dict[str, list[RunResults]]:
    """Runs grouped by scenario key, the paper's first, in `load_runs` order."""
    grouped: dict[str, list[RunResults]] = {}
    for run in runs:
        grouped.setdefault(run.scenario, []).append(run)
    return grouped
