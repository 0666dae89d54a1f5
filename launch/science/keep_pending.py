"""Policy-only copies of a run's protocol checkpoints that are not evaluated yet, for committing
beside the run's collected results, so that a machine lost between sessions loses no point of
the success curve (`collect` keeps only the final policy; the run directory is not committed):

    python launch/science/keep_pending.py RUN_DIR OUT_DIR [--every 10000]

(with `dclpp_dist` importable: the science venv, PYTHONPATH at the repository). For each
`step_N.pt` of RUN_DIR/checkpoints with N a multiple of --every and no `step_N.eval.json` in
RUN_DIR or OUT_DIR, it writes OUT_DIR/pending/checkpoints/step_N.pt (a few hundred KB: what
`evaluate` needs, no optimiser state). On a new machine, `dclpp-dist evaluate
OUT_DIR/pending/checkpoints/step_N.pt --tasks 100` plays one, and the next call of this script
moves its `.eval.*` files into OUT_DIR/checkpoints, where `report` reads them. A pending copy
whose evaluation is in OUT_DIR/checkpoints is removed, and so is pending/ once it is empty.
RUN_DIR may be gone (the lost machine): then only the pending copies are looked after.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from pathlib import Path

from dclpp_dist.evaluation.results_bundle import policy_only
from dclpp_dist.learning.checkpoint import (
    CHECKPOINT_DIR,
    checkpoint_steps,
    list_checkpoints,
    load_checkpoint,
    save_checkpoint,
)

EVAL = re.compile(r"^(step_\d+)\.eval(\.\d+tasks)?\.(json|csv)$")
PENDING_DIR = "pending"


def keep_pending(run_dir: Path, out_dir: Path, every: int) -> dict[str, list[int]]:
    """Write, adopt and remove pending copies as the module says; returns the env steps of
    each: {"kept": [...], "adopted": [...], "removed": [...], "pending": [...]}."""
    done: dict[str, list[int]] = {"kept": [], "adopted": [], "removed": []}
    out_ckpt = out_dir / CHECKPOINT_DIR
    pending_run = out_dir / PENDING_DIR  # a run directory of its own: checkpoints/step_N.pt
    pending = pending_run / CHECKPOINT_DIR
    for p in sorted(pending.iterdir()) if pending.is_dir() else []:
        m = EVAL.match(p.name)
        if m:  # an evaluation played on the pending copy: it belongs with the others
            out_ckpt.mkdir(parents=True, exist_ok=True)
            shutil.move(str(p), out_ckpt / p.name)
            if p.suffix == ".json":
                done["adopted"].append(int(m.group(1)[len("step_") :]))

    def evaluated(ckpt: Path) -> bool:
        return (out_ckpt / ckpt.with_suffix(".eval.json").name).exists()

    for p in list_checkpoints(run_dir):
        steps = checkpoint_steps(p)
        if steps % every or p.with_suffix(".eval.json").exists() or evaluated(p):
            continue
        if not (pending / p.name).exists():
            save_checkpoint(pending_run, steps, policy_only(load_checkpoint(p)))
            done["kept"].append(steps)
    for p in list_checkpoints(pending_run):
        if evaluated(p):
            p.unlink()
            done["removed"].append(checkpoint_steps(p))
    if pending.is_dir() and not any(pending.iterdir()):
        shutil.rmtree(pending_run)
    done["pending"] = [checkpoint_steps(p) for p in list_checkpoints(pending_run)]
    return done


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("out_dir", type=Path)
    ap.add_argument("--every", type=int, default=10_000, help="the protocol's checkpoint grid")
    args = ap.parse_args(argv)
    if args.every <= 0:
        print(f"error: --every must be positive, got {args.every}", file=sys.stderr)
        return 2
    if not args.run_dir.is_dir() and not (args.out_dir / PENDING_DIR).is_dir():
        print(
            f"error: {args.run_dir}: no such run directory (and no pending copies in "
            f"{args.out_dir})",
            file=sys.stderr,
        )
        return 2
    done = keep_pending(args.run_dir, args.out_dir, args.every)
    name = args.out_dir.name
    print(
        f"{name}: kept {done['kept'] or 'none'}, evaluations adopted {done['adopted'] or 'none'}, "
        f"removed {done['removed'] or 'none'}; pending now {done['pending'] or 'none'}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
