"""Checkpoints: one file per save, written atomically, loaded with `weights_only=True` only.

A checkpoint is a dict of tensors and plain values (never pickled objects):
`{"format", "package_version", "variant", "config", "env_steps", "episodes", "learner", ...}`.
Writing goes to a temporary file in the same directory, is fsynced, then renamed over the final
name, so an interrupted write never replaces a good checkpoint.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch

from dclpp_dist import __version__
from dclpp_dist.atomic import write_atomic
from dclpp_dist.errors import UserError

CHECKPOINT_FORMAT = 1
CHECKPOINT_DIR = "checkpoints"
_NAME = re.compile(r"^step_(\d{9})\.pt$")
REQUIRED_KEYS = ("format", "package_version", "variant", "config", "env_steps", "learner")


class CheckpointDamaged(UserError):
    """A checkpoint file that does not load (truncated, corrupt, not ours): an older one may."""


def checkpoint_name(env_steps: int) -> str:
    return f"step_{env_steps:09d}.pt"


def checkpoint_steps(path: Path) -> int:
    """`step_000010000.pt` -> 10000."""
    return int(path.stem.split("_", 1)[1])


def save_checkpoint(run_dir: str | Path, env_steps: int, payload: dict[str, Any]) -> Path:
    """Write `payload` as `<run_dir>/checkpoints/step_<env_steps>.pt` atomically; returns the path."""
    directory = Path(run_dir) / CHECKPOINT_DIR
    directory.mkdir(parents=True, exist_ok=True)
    final = directory / checkpoint_name(env_steps)
    full = {
        "format": CHECKPOINT_FORMAT,
        "package_version": __version__,
        "env_steps": env_steps,
        **payload,
    }
    write_atomic(final, lambda f: torch.save(full, f))
    return final


def list_checkpoints(run_dir: str | Path) -> list[Path]:
    """The run's checkpoints, oldest first (temporary files of interrupted writes excluded)."""
    directory = Path(run_dir) / CHECKPOINT_DIR
    if not directory.is_dir():
        return []
    return sorted(p for p in directory.iterdir() if _NAME.match(p.name))


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    found = list_checkpoints(run_dir)
    return found[-1] if found else None


def load_failure_reason(exc: Exception, limit: int = 100) -> str:
    """torch's reason in a few whole words: its messages run to pages, and pickle's are a bare
    opcode number ("101")."""
    kind = type(exc).__name__
    text = " ".join(str(exc).split())
    if not text or text.isdigit():
        return kind
    if len(text) > limit:
        text = text[: text.rfind(" ", 0, limit) if " " in text[:limit] else limit] + " …"
    return f"{kind}: {text}"


def load_checkpoint(path: str | Path, expected_variant: str | None = None) -> dict[str, Any]:
    """A checkpoint's dict, or a UserError for a missing, corrupt, foreign or mismatched file."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"checkpoint not found: {p}")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files
        raise CheckpointDamaged(
            f"{p}: not a readable checkpoint ({load_failure_reason(exc)}); expected a "
            f"checkpoints/step_N.pt written by `dclpp-dist train`"
        ) from None
    if not isinstance(data, dict) or any(k not in data for k in REQUIRED_KEYS):
        raise CheckpointDamaged(f"{p}: not a dclpp-dist checkpoint (missing keys)")
    if data["format"] != CHECKPOINT_FORMAT:
        raise UserError(
            f"{p}: checkpoint format {data['format']} is not supported "
            f"(this version reads {CHECKPOINT_FORMAT})"
        )
    if expected_variant is not None and data["variant"] != expected_variant:
        raise UserError(
            f"{p}: checkpoint is of variant {data['variant']!r}, expected {expected_variant!r}"
        )
    return data


def newest_good_checkpoint(
    run_dir: str | Path, expected_variant: str | None = None
) -> tuple[Path, dict[str, Any], list[str]]:
    """The newest checkpoint of `run_dir` that loads, its dict, and why each newer one did not.

    UserError when none loads (one line naming each) or the run has none.
    """
    skipped: list[str] = []
    for path in reversed(list_checkpoints(run_dir)):
        try:
            return path, load_checkpoint(path, expected_variant), skipped
        except CheckpointDamaged as exc:
            reason = str(exc).removeprefix(f"{path}: ").split(";")[0]
            skipped.append(f"{path.name}: {reason}")
    if not skipped:
        raise UserError(f"--resume {run_dir}: the run directory has no checkpoint yet")
    raise UserError(f"--resume {run_dir}: no checkpoint loads: {'; '.join(skipped)}")
