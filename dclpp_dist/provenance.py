"""Where a result came from: the package's code commit, its version, the host and its CPU model.

Run logs and evaluation files record these, so that a figure names the code and the machine
that produced it (timings and even float results differ between CPU models).

    provenance()   # {"code_commit": "286a5e4...", "package_version": "0.1.0",
                   #  "host": "vm", "cpu_model": "AMD EPYC", "cpus": 2}
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path
from typing import Any


def code_commit() -> str:
    """The package's git commit: $DCLPP_GIT_COMMIT, else `git rev-parse` of its checkout
    ("-dirty" when tracked files differ from it), else "unknown" (an installed wheel)."""
    if os.environ.get("DCLPP_GIT_COMMIT"):
        return os.environ["DCLPP_GIT_COMMIT"]
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if out.returncode != 0:
            return "unknown"
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() + ("-dirty" if dirty else "")


def cpu_model(cpuinfo: str | Path = "/proc/cpuinfo") -> str:
    """The CPU's model name (`/proc/cpuinfo`), else platform.processor(), else "unknown"."""
    try:
        for line in Path(cpuinfo).read_text(errors="replace").splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                return value.strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def provenance() -> dict[str, Any]:
    """code_commit, package_version, host, cpu_model and cpus of this process."""
    from dclpp_dist import __version__

    return {
        "code_commit": code_commit(),
        "package_version": __version__,
        "host": platform.node(),
        "cpu_model": cpu_model(),
        "cpus": os.cpu_count(),
    }
