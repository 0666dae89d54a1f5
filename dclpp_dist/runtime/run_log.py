"""Reading a run's session log, `<run_dir>/run_log.jsonl` (written by `runtime.wiring.append_run_log`).

One JSON object per line: a "start" event when a session begins, then "stop" when it ends, or
"failed" when `run.stop_on_nonfinite` stopped it (its `reason` is the one line the user saw:
`training stopped: non-finite ... after N updates; last good checkpoint: ...`), or "crashed" when
an error ended the learner (its `reason` names it; the final checkpoint was still written if it
could be). Each carries the env steps and updates at that moment, the commit, host and machine;
a learner's "stop" its `stopped_by` (the signal's name, or "finished"); inside a Slurm job every
event has a `slurm` object (job, array task, node, restart count: `runtime.slurm_env`). A line
that does not parse (a session killed mid-write) is skipped, not fatal: the log is a record, not
a control file.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

RUN_LOG_NAME = "run_log.jsonl"


def read_run_log(run_dir: str | Path) -> list[dict[str, Any]]:
    """The events of `run_dir`'s session log, oldest first ([] when there is no log)."""
    path = Path(run_dir) / RUN_LOG_NAME
    if not path.is_file():
        return []
    out = []
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            event = json.loads(line)
        except ValueError:
            continue
        if isinstance(event, dict):
            out.append(event)
    return out


def non_finite_stop(log: list[dict[str, Any]]) -> tuple[int, str] | None:
    """(env steps, reason) of the newest "failed" event when no later session started (a
    resumed run that went on is judged by its later sessions), else None."""
    for event in reversed(log):
        if event.get("event") == "start":
            return None
        if event.get("event") == "failed":
            return int(event.get("env_steps") or 0), str(event.get("reason"))
    return None


def logged_env_steps(log: list[dict[str, Any]]) -> int | None:
    """The most env steps any event of the log records, None when it records none."""
    steps = [int(e["env_steps"]) for e in log if isinstance(e.get("env_steps"), int)]
    return max(steps) if steps else None
