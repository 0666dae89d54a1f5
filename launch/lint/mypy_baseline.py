"""The package's type check against a baseline that may only shrink.

    python launch/lint/mypy_baseline.py            # fails on any error the baseline lacks
    python launch/lint/mypy_baseline.py --update   # rewrite the baseline (only ever smaller)

Each mypy error is keyed by file, error code and message, without its line number, so that
moving code does not churn the baseline; a key may occur as often as the baseline counts it.
`--update` refuses to add an error (only the first one, with no baseline file, takes them all): fix it, or silence that one line with a
`# type: ignore[code]` and a reason.
"""

from __future__ import annotations

import argparse
import collections
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
BASELINE = ROOT / "launch" / "lint" / "mypy-baseline.txt"
LINE = re.compile(
    r"^(?P<path>[^:]+):\d+(?::\d+)?: error: (?P<message>.*?)\s+\[(?P<code>[a-z-]+)\]$"
)


def current_errors() -> collections.Counter[str]:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "--no-error-summary", "dclpp_dist"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    if proc.returncode not in (0, 1) or proc.stderr.strip():
        sys.exit(f"mypy did not run: {proc.stderr.strip() or proc.stdout[-2000:]}")
    keys: collections.Counter[str] = collections.Counter()
    for line in proc.stdout.splitlines():
        m = LINE.match(line)
        if m:
            keys[f"{m['path']}: [{m['code']}] {m['message']}"] += 1
    return keys


def read_baseline() -> collections.Counter[str]:
    if not BASELINE.is_file():
        return collections.Counter()
    lines = [ln for ln in BASELINE.read_text().splitlines() if ln and not ln.startswith("#")]
    return collections.Counter(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--update", action="store_true", help="rewrite the baseline (shrink only)")
    args = parser.parse_args()
    now, base = current_errors(), read_baseline()
    new = now - base
    if new and not (args.update and not BASELINE.is_file()):  # the first --update starts it
        print(f"mypy: {sum(new.values())} error(s) not in {BASELINE.relative_to(ROOT)}:")
        for key, n in sorted(new.items()):
            print(f"  {key}" + (f"  (x{n})" if n > 1 else ""))
        print("fix them (run `python -m mypy dclpp_dist` for line numbers)")
        return 1
    gone = sum((base - now).values())
    if args.update:
        header = "# mypy errors of dclpp_dist accepted for now; may only shrink (launch/lint/mypy_baseline.py)\n"
        BASELINE.write_text(header + "".join(f"{k}\n" for k in sorted(now.elements())))
        print(f"mypy baseline: {sum(now.values())} error(s), {gone} fewer than before")
    else:
        note = f"; {gone} fixed since the baseline: run with --update to shrink it" if gone else ""
        print(f"mypy: no new errors ({sum(now.values())} in the baseline{note})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
