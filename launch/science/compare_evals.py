"""Two evaluations of one checkpoint, task by task: does the evaluator change the result?

python launch/science/compare_evals.py ORIGINAL.eval.json REEVAL.eval.json [ORIGINAL REEVAL ...]

Prints one Markdown row per pair: the run, each evaluation's success with the commit and host
that played it ("not recorded" for files older than provenance), the tasks whose outcome changed
(and how: e.g. collision→success), the successes each way with the exact McNemar p-value, and the
tasks played to the same number of steps. Task seeds must match: a pair on different tasks is an
error, not a row.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

HEADER = (
    "| run | original | re-evaluated | outcomes changed | solved only by original / only by "
    "re-evaluation (McNemar p) | same length |\n|---|---|---|---|---|---:|"
)


def _who(doc: dict) -> str:
    commit = doc.get("code_commit")
    host = doc.get("host")
    if not commit and not host:
        return "not recorded"
    return f"{(commit or 'unknown')[:7]} on {host or 'unknown'} ({doc.get('cpu_model') or '?'})"


def compare(original: dict, reeval: dict, name: str) -> str:
    """One Markdown row comparing two evaluation documents of the same checkpoint."""
    from dclpp_dist.errors import UserError
    from dclpp_dist.evaluation.metrics import outcome
    from dclpp_dist.evaluation.paired import task_successes
    from dclpp_dist.evaluation.statistics import mcnemar_exact

    a = {int(e["task_seed"]): e for e in original["episodes"]}
    b = {int(e["task_seed"]): e for e in reeval["episodes"]}
    if set(a) != set(b):
        raise UserError(f"{name}: the two evaluations played different tasks")
    changes = Counter(
        f"{outcome(a[s])}→{outcome(b[s])}" for s in a if outcome(a[s]) != outcome(b[s])
    )
    solved_a = {s for s, ok in task_successes(original).items() if ok}
    solved_b = {s for s, ok in task_successes(reeval).items() if ok}
    only_a, only_b = len(solved_a - solved_b), len(solved_b - solved_a)
    same_length = sum(int(a[s]["steps"]) == int(b[s]["steps"]) for s in a)
    n = len(a)
    changed = ", ".join(f"{k} {v}" for k, v in sorted(changes.items())) or "none"
    return (
        f"| {name} | {100 * len(solved_a) / n:.0f} % ({_who(original)}) | "
        f"{100 * len(solved_b) / n:.0f} % ({_who(reeval)}) | {sum(changes.values())}: {changed} | "
        f"{only_a} / {only_b} (p = {mcnemar_exact(only_a, only_b):.2f}) | {same_length} of {n} |"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("files", nargs="+", metavar="EVAL_JSON", help="original, re-evaluation")
    args = parser.parse_args(argv)
    from dclpp_dist.errors import UserError
    from dclpp_dist.evaluation.eval_results import read_eval_results

    if len(args.files) % 2:
        parser.error("give the evaluations in pairs: ORIGINAL REEVAL [ORIGINAL REEVAL ...]")
    rows = [HEADER]
    try:
        for orig, new in zip(args.files[::2], args.files[1::2]):
            name = Path(orig).resolve().parent.parent.name
            rows.append(compare(read_eval_results(orig), read_eval_results(new), name))
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
