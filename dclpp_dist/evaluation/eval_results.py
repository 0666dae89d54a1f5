"""Evaluation result files: `<checkpoint>.eval.json` and `.eval.csv` beside each checkpoint.

`checkpoints/step_000010000.pt` evaluated on the protocol's 100 validation tasks is written to
`checkpoints/step_000010000.eval.json`; on the first N < 100 of them to
`step_000010000.eval.Ntasks.json` beside it, so that a quick look never replaces the protocol's
result (and a second evaluation on the same tasks replaces the first only when asked):

    {"schema": 1, "checkpoint": "step_000010000.pt", "env_steps": 10000, "variant": "b0",
     "run_seed": 1, "n_tasks": 100, "metrics": summarize_episodes(episodes),
     "episodes": [{task_seed, speed_limit_mps, steps, time_s, path_length_m, arrived, collided,
                   left_world, truncated}, ...],
     "code_commit": ..., "package_version": ..., "host": ..., "cpu_model": ...}

plus any extra `meta` keys the evaluator adds (e.g. "device"), which readers ignore. The CSV holds
one row per episode (`CSV_COLUMNS`). Both are written atomically, the CSV first: a JSON file
present means the evaluation of that checkpoint finished.
"""

from __future__ import annotations

import csv
import io
import json
import re
from pathlib import Path
from typing import Any

from dclpp_dist.atomic import write_atomic
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.metrics import EPISODE_FIELDS, outcome, summarize_episodes
from dclpp_dist.learning.checkpoint import CHECKPOINT_DIR

EVAL_SCHEMA = 1
REQUIRED_META = ("env_steps", "variant", "run_seed")
REQUIRED_KEYS = (
    "schema",
    "checkpoint",
    "env_steps",
    "variant",
    "run_seed",
    "n_tasks",
    "metrics",
    "episodes",
)
CSV_COLUMNS = (
    "checkpoint",
    "env_steps",
    "variant",
    "run_seed",
    "task_seed",
    "speed_limit_mps",
    "outcome",
    "steps",
    "time_s",
    "path_length_m",
    "arrived",
    "collided",
    "left_world",
    "truncated",
)
PROTOCOL_TASKS = 100
"""The protocol's task count: its evaluation file has no task count in its name."""
_EVAL_NAME = re.compile(r"^step_(\d{9})\.eval(?:\.(\d+)tasks)?\.json$")
_INT_FIELDS = ("task_seed", "steps")
_FLOAT_FIELDS = ("speed_limit_mps", "time_s", "path_length_m")
_BOOL_FIELDS = ("arrived", "collided", "left_world", "truncated")


def _suffix(n_tasks: int) -> str:
    return "" if int(n_tasks) == PROTOCOL_TASKS else f".{int(n_tasks)}tasks"


def eval_json_path(checkpoint_path: str | Path, n_tasks: int = PROTOCOL_TASKS) -> Path:
    """`.../step_000010000.pt` -> `.../step_000010000.eval.json` (100 tasks) or
    `.../step_000010000.eval.10tasks.json` (the first 10)."""
    return Path(checkpoint_path).with_suffix(f".eval{_suffix(n_tasks)}.json")


def eval_csv_path(checkpoint_path: str | Path, n_tasks: int = PROTOCOL_TASKS) -> Path:
    """`.../step_000010000.pt` -> `.../step_000010000.eval.csv` (or `.eval.10tasks.csv`)."""
    return Path(checkpoint_path).with_suffix(f".eval{_suffix(n_tasks)}.csv")


def list_eval_results(run_dir: str | Path) -> list[Path]:
    """The run's evaluation JSON files (every task count), oldest checkpoint first."""
    directory = Path(run_dir) / CHECKPOINT_DIR
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if _EVAL_NAME.match(p.name))


def _plain_episode(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary with the known fields as plain int/float/bool (env values may be numpy)."""
    missing = [k for k in EPISODE_FIELDS if k not in summary]
    if missing:
        raise ValueError(f"episode summary lacks {', '.join(missing)}")
    plain = dict(summary)
    plain.update({k: int(summary[k]) for k in _INT_FIELDS})
    plain.update({k: float(summary[k]) for k in _FLOAT_FIELDS})
    plain.update({k: bool(summary[k]) for k in _BOOL_FIELDS})
    return plain


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "item"):  # numpy and torch scalars among extra fields
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")


def _write_atomic(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text), binary=False)


def refuse_replacing(json_path: Path, checkpoint_name: str, n_tasks: int) -> None:
    """UserError when `json_path` holds a readable evaluation (one hours of play may have made)."""
    if not json_path.exists():
        return
    try:
        read_eval_results(json_path)
    except UserError:
        return  # unreadable: nothing in it to lose
    raise UserError(
        f"{json_path} exists: {checkpoint_name} is already evaluated on {n_tasks} tasks; "
        f"--force replaces that evaluation"
    )


def write_eval_results(
    checkpoint_path: str | Path,
    meta: dict[str, Any],
    summaries: list[dict[str, Any]],
    overwrite: bool = False,
) -> tuple[Path, Path]:
    """Write the evaluation of one checkpoint; returns (json_path, csv_path).

    `meta` needs env_steps, variant and run_seed; its other keys are stored as they are. The
    file name carries the task count (`eval_json_path`); an existing evaluation on the same
    number of tasks is a UserError unless `overwrite` (`evaluate --force`); an unreadable one
    (a torn or hand-damaged file) holds no result and is replaced.
    """
    checkpoint_path = Path(checkpoint_path)
    missing = [k for k in REQUIRED_META if k not in meta]
    if missing:
        raise ValueError(f"evaluation meta lacks {', '.join(missing)}")
    episodes = [_plain_episode(s) for s in summaries]
    json_path = eval_json_path(checkpoint_path, len(episodes))
    csv_path = eval_csv_path(checkpoint_path, len(episodes))
    if not overwrite:
        refuse_replacing(json_path, checkpoint_path.name, len(episodes))
    doc = {
        **meta,
        "schema": EVAL_SCHEMA,
        "checkpoint": checkpoint_path.name,
        "env_steps": int(meta["env_steps"]),
        "variant": str(meta["variant"]),
        "run_seed": int(meta["run_seed"]),
        "n_tasks": len(episodes),
        "metrics": summarize_episodes(episodes),
        "episodes": episodes,
    }

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for episode in episodes:
        writer.writerow(
            {
                **episode,
                "checkpoint": doc["checkpoint"],
                "env_steps": doc["env_steps"],
                "variant": doc["variant"],
                "run_seed": doc["run_seed"],
                "outcome": outcome(episode),
            }
        )
    _write_atomic(csv_path, buf.getvalue())
    _write_atomic(json_path, json.dumps(doc, indent=1, default=_json_default) + "\n")
    return json_path, csv_path


def read_eval_results(path: str | Path) -> dict[str, Any]:
    """The evaluation document at `path`, or a UserError for a missing, corrupt or foreign file."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"evaluation result not found: {p}")
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(
            f"{p}: not a readable evaluation result ({type(exc).__name__}: "
            f"{str(exc).splitlines()[0][:100]})"
        ) from None
    if not isinstance(doc, dict):
        raise UserError(f"{p}: not a dclpp-dist evaluation result (not a JSON object)")
    missing = [k for k in REQUIRED_KEYS if k not in doc]
    if missing:
        raise UserError(f"{p}: not a dclpp-dist evaluation result (missing {', '.join(missing)})")
    if doc["schema"] != EVAL_SCHEMA:
        raise UserError(
            f"{p}: evaluation schema {doc['schema']!r} is not supported "
            f"(this version reads {EVAL_SCHEMA})"
        )
    problems = []
    for key, kind in (
        ("env_steps", int),
        ("run_seed", int),
        ("n_tasks", int),
        ("variant", str),
        ("checkpoint", str),
        ("metrics", dict),
        ("episodes", list),
    ):
        if not isinstance(doc[key], kind) or isinstance(doc[key], bool):
            problems.append(f"{key} is not {kind.__name__}")
    if not problems:
        if doc["n_tasks"] != len(doc["episodes"]):
            problems.append(f"n_tasks {doc['n_tasks']} != {len(doc['episodes'])} episodes")
        rates = doc["metrics"].get("rates")
        if not isinstance(rates, dict) or not isinstance(rates.get("success"), (int, float)):
            problems.append("metrics.rates.success is missing")
    if problems:
        raise UserError(f"{p}: corrupt evaluation result ({'; '.join(problems)})")
    return doc
