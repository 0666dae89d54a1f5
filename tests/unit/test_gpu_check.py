"""launch/gpu_check.sh dry run (CUDA treated as absent): every step skipped, a table, exit 0."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "launch" / "gpu_check.sh"
STEPS = [
    "tests",
    "bench-b0-eager-p0",
    "bench-b0-compile+cudagraphs-p4",
    "bench-g2-cudagraphs-p0",
    "bench-b0-compile+cudagraphs-p0-device-replay",
    "train-serial",
    "train-resume",
    "train-dist",
]


def _dry_run(tmp_path, **env):
    out = tmp_path / "out"
    result = subprocess.run(
        ["bash", str(SCRIPT)],
        capture_output=True,
        text=True,
        timeout=300,
        env={
            **os.environ,
            "PYTHON": sys.executable,
            "OUT": str(out),
            "GPU_CHECK_NO_CUDA": "1",
            "WHEELS": str(tmp_path / "no-wheels"),
            **env,
        },
    )
    rows = [line.split("\t") for line in (out / "results.tsv").read_text().splitlines()]
    return result, {name: (res, detail) for name, res, detail in rows}, out


@pytest.mark.skipif(not SCRIPT.is_file(), reason="no launch/gpu_check.sh")
def test_dry_run_skips_every_step_and_ends_with_the_table(tmp_path):
    result, rows, out = _dry_run(tmp_path)
    assert result.returncode == 0, result.stdout[-2000:]
    for step in STEPS:
        assert rows[step] == ("SKIP", "skipped: no CUDA"), step
    assert rows["imports"][0] == "PASS"
    assert len([r for r in rows if r.startswith("bench-")]) == 17
    # Versions first, the PASS/FAIL table last; the log on disk holds the same.
    log = (out / "gpu_check.log").read_text()
    for name in ("torch", "tensordict", "torchrl", "eclipse-zenoh"):
        assert f"\n{name} " in log, name
    assert log.index("torchrl") < log.index("=== tests") < log.index("step   ")
    assert result.stdout.rstrip().endswith(f"log in {out}")


@pytest.mark.skipif(not SCRIPT.is_file(), reason="no launch/gpu_check.sh")
def test_a_failed_step_is_in_the_table_and_fails_the_check(tmp_path):
    result, rows, _ = _dry_run(tmp_path, VARIANTS="b0", MODES="eager warp-speed")
    assert result.returncode == 1
    assert rows["bench-warp-speed"][0] == "FAIL"
    assert rows["bench-b0-eager-p0"] == ("SKIP", "skipped: no CUDA")
