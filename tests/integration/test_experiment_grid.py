"""`dclpp-dist experiment` end to end on a tiny grid: train, evaluate, report; a rerun skips all."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

from tests.runtime_helpers import child_env

pytestmark = pytest.mark.slow

TINY_GRID = [
    "--set",
    "scenario.n_obstacles=4",
    "--set",
    "scenario.n_obstacles_consider_robot=2",
    "--set",
    "scenario.max_steps=30",
    "--set",
    "run.warmup_episodes=1",
    "--set",
    "replay.capacity=5000",
    "--set",
    "transport.chunk_transitions=10",
    "--set",
    "run.checkpoint_every_env_steps=40",
    "--set",
    "sac.utd_ratio=0.2",
]


def run_grid(root):
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "experiment",
            "--variants",
            "b0",
            "--seeds",
            "1,2",
            "--actors",
            "1",
            "--env-steps",
            "80",
            "--root",
            str(root),
            "--tasks",
            "2",
            "--workers",
            "1",
            *TINY_GRID,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=child_env(),
    )


def test_tiny_grid_trains_evaluates_reports_and_resumes(tmp_path):
    first = run_grid(tmp_path)
    assert first.returncode == 0, first.stderr[-3000:]
    for seed in (1, 2):
        run = tmp_path / f"b0_seed{seed}"
        names = sorted(p.name for p in (run / "checkpoints").glob("step_*.pt"))
        assert names[-1] == "step_000000080.pt", names
        # On fewer than 100 tasks an evaluation is filed as .eval.<N>tasks.json, beside any other.
        assert sorted(p.name for p in (run / "checkpoints").glob("*.eval.2tasks.json")) == [
            "step_000000040.eval.2tasks.json",
            "step_000000080.eval.2tasks.json",
        ]
    table = (tmp_path / "report" / "results.md").read_text()
    assert "Clearance (B0)" in table and "Range (E3)" not in table
    png = (tmp_path / "report" / "success_curves.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 10_000
    started = time.monotonic()
    second = run_grid(tmp_path)
    assert second.returncode == 0, second.stderr[-2000:]
    assert "skip" in (second.stdout + second.stderr).lower()
    assert time.monotonic() - started < 60
