"""The default profile trains: `train --serial --config configs/smoke.yaml` (variant B0, the
paper's networks and SAC settings, eq. 5 with the default 1 cm floor) runs its 2,000 env steps
and 2,000 updates on seeds 1-3 without a stop, and every health file it writes is finite.

With the paper's ε = 1e-8 (`--profile paper-exact`) B0 stopped inside the PID warm start after
300-500 updates (critic Adam state of the encoder offset α non-finite), which is what this test
guards against on what a user runs. The serial form, not `--actors 2`: three 2-actor runs cost
CI several minutes more for the same learner (about 100 s per seed here, serial).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tests.runtime_helpers import child_env

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_default_profile_trains_the_smoke_run_without_a_stop(tmp_path, seed):
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "train",
            "--serial",
            "--config",
            str(ROOT / "configs" / "smoke.yaml"),
            "--set",
            f"run.seed={seed}",
            "--run-dir",
            str(run_dir),
        ],
        capture_output=True,
        text=True,
        timeout=900,
        env=child_env(),
    )
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert "training stopped" not in out and "non-finite" not in out, out[-3000:]
    stored = json.loads((run_dir / "config.json").read_text())
    assert stored["observation"]["variant"] == "b0"
    assert stored["model"]["reciprocal_floor_m"] == 0.01
    events = [json.loads(line) for line in (run_dir / "run_log.jsonl").read_text().splitlines()]
    assert events[-1]["event"] == "stop" and events[-1]["env_steps"] >= 2000, events[-1]
    health = sorted((run_dir / "checkpoints").glob("step_*.health.json"))
    assert len(health) >= 2, health  # checkpoints every 1,000 env steps
    for path in health:
        doc = json.loads(path.read_text())
        assert all(math.isfinite(float(v)) for v in doc.values()), (path.name, doc)
        assert doc["critic_optim_nonfinite"] == 0 and doc["actor_optim_nonfinite"] == 0, doc
