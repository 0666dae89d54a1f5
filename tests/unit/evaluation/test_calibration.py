"""Scenario calibration: the pick rule, rate blocks, trip lengths, and the sweep script."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dclpp_dist.evaluation.calibration import (
    SweepPoint,
    format_table,
    pick_setting,
    rate_block,
    trip_lengths,
)

ROOT = Path(__file__).resolve().parents[3]


def row(n, pid, avoider, d=None):
    return {
        "n_obstacles": n,
        "n_obstacles_consider_robot": SweepPoint(n).n_aware,
        "min_start_goal_distance_m": d,
        "agents": {
            "pid": {"success_rate": pid, "collision_rate": 1 - pid, "n_tasks": 20},
            "avoider": {"success_rate": avoider, "collision_rate": 0.0, "n_tasks": 20},
        },
        "density": {"area_fraction": 0.05, "mean_free_path_m": 10.0},
        "trip_length": {"median_m": 9.0},
    }


def test_the_aware_share_is_kept_at_sixty_percent():
    assert [SweepPoint(n).n_aware for n in (20, 30, 40, 50, 60)] == [12, 18, 24, 30, 36]
    assert SweepPoint(40).overrides() == [
        "scenario.n_obstacles=40",
        "scenario.n_obstacles_consider_robot=24",
    ]
    assert SweepPoint(20, min_start_goal_distance_m=8.0).overrides()[-1] == (
        "scenario.min_start_goal_distance_m=8.0"
    )


def test_pick_takes_the_best_avoider_among_points_pid_fails():
    rows = [row(20, 0.55, 0.95), row(30, 0.35, 0.93), row(40, 0.28, 0.90), row(50, 0.2, 0.85)]
    choice = pick_setting(rows, pid_max=0.30)
    assert choice["n_obstacles"] == 40 and choice["avoider_high"]
    # PID's bound is inclusive, and the avoider outranks the count.
    rows = [row(30, 0.30, 0.80), row(40, 0.25, 0.88)]
    assert pick_setting(rows)["n_obstacles"] == 40


def test_pick_breaks_ties_to_the_fewest_obstacles_and_says_when_the_avoider_is_low():
    rows = [row(60, 0.1, 0.6), row(40, 0.2, 0.6), row(50, 0.15, 0.6)]
    choice = pick_setting(rows, pid_max=0.30, avoider_min=0.8)
    assert choice["n_obstacles"] == 40 and not choice["avoider_high"]


def test_pick_chooses_nothing_when_pid_always_wins_too_often():
    assert pick_setting([row(20, 0.6, 0.95), row(60, 0.31, 0.7)], pid_max=0.30) is None


def test_rate_block_counts_and_wilson_interval():
    summaries = [{"arrived": True, "collided": False}] * 3 + [{"arrived": False, "collided": True}]
    block = rate_block(summaries)
    assert (block["success"], block["collision"], block["n_tasks"]) == (3, 1, 4)
    assert block["success_rate"] == 0.75 and block["collision_rate"] == 0.25
    lo, hi = block["success_wilson95"]
    assert lo < 0.75 < hi


def test_trip_lengths_hand_computed():
    class Lay:
        def __init__(self, d):
            self.start, self.goal = np.array([0.0, 0.0, 0.0]), np.array([d, 0.0])

    t = trip_lengths([Lay(d) for d in (2.0, 4.0, 6.0, 8.0)])
    assert t["mean_m"] == 5.0 and t["median_m"] == 5.0 and t["share_under_5m"] == 0.5
    assert t["q25_m"] == 3.5 and t["q75_m"] == 6.5


def test_table_has_one_line_per_point_and_a_header():
    text = format_table([row(20, 0.55, 0.95), row(40, 0.28, 0.9)])
    lines = text.splitlines()
    assert len(lines) == 3 and "55%" in lines[1] and "28%" in lines[2]


@pytest.mark.slow
def test_calibration_script_plays_calibration_seeds_and_writes_the_choice(tmp_path):
    out = tmp_path / "sweep.json"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "launch" / "science" / "calibrate_dense.py"),
            "--counts",
            "2,4",
            "--tasks",
            "2",
            "--workers",
            "1",
            "--pid-max",
            "1.0",
            "--set",
            "scenario.max_steps=40",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert [r["n_obstacles"] for r in doc["rows"]] == [2, 4]
    assert [r["n_obstacles_consider_robot"] for r in doc["rows"]] == [1, 2]
    assert all(r["agents"][a]["n_tasks"] == 2 for r in doc["rows"] for a in ("pid", "avoider"))
    assert doc["first_seed"] == 5_000_001 and doc["choice"]["n_obstacles"] in (2, 4)
    assert "chosen:" in proc.stdout and len(proc.stdout.strip().splitlines()) == 4


def test_the_rule_over_several_sweep_files_plays_nothing_and_refuses_a_mismatch(tmp_path):
    script = str(ROOT / "launch" / "science" / "calibrate_dense.py")

    def sweep(name, rows, tasks=50):
        path = tmp_path / name
        doc = {"first_seed": 5_000_001, "tasks_per_point": tasks, "rows": rows}
        path.write_text(json.dumps(doc))
        return str(path)

    near = sweep("a.json", [row(30, 0.42, 0.62), row(40, 0.24, 0.40)])
    far = sweep("b.json", [row(20, 0.28, 0.72, d=8.0)])
    out = tmp_path / "merged.json"
    proc = subprocess.run(
        [sys.executable, script, "--from-json", near, far, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = json.loads(out.read_text())
    assert len(doc["rows"]) == 3 and doc["tasks_per_point"] == 50
    assert doc["choice"]["n_obstacles"] == 20 and doc["choice"]["min_start_goal_distance_m"] == 8
    assert "chosen: 20 obstacles" in proc.stdout

    other = sweep("c.json", [row(50, 0.2, 0.3)], tasks=20)
    bad = subprocess.run(
        [sys.executable, script, "--from-json", near, other], capture_output=True, text=True
    )
    assert bad.returncode == 2 and "different task counts" in bad.stderr
    assert "Traceback" not in bad.stderr
