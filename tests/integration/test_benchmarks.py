"""`dclpp-dist bench scaling` and `bench soak` as real processes with tiny budgets: JSON last."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from tests.runtime_helpers import SMALL_MODEL, TINY, child_env

pytestmark = pytest.mark.slow


def run_bench(args: list[str], tmp_path, timeout_s: float = 150.0) -> dict:
    """`python -m dclpp_dist bench ARGS` in its own process group; the last stdout line as JSON."""
    err_path = tmp_path / "stderr.log"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "dclpp_dist", "bench", *args],
            stdout=subprocess.PIPE,
            stderr=err,
            text=True,
            env=child_env(),
            start_new_session=True,
        )
    try:
        out, _ = proc.communicate(timeout=timeout_s)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    log = err_path.read_text()
    assert proc.returncode == 0, log[-3000:]
    assert "Traceback" not in log, log[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_scaling_reports_the_collection_rate_of_one_actor(tmp_path):
    result = run_bench(
        ["scaling", "--actors", "1", "--seconds", "5", "--warmup", "2", *TINY], tmp_path
    )
    for key in (
        "actors",
        "env_steps_per_s",
        "per_actor_steps_per_s",
        "efficiency",
        "free_cores",
        "goal",
        "variant",
        "seconds",
    ):
        assert key in result
    assert result["actors"] == [1] and result["seconds"] == 5.0
    assert result["env_steps_per_s"]["1"] > 0
    assert len(result["per_actor_steps_per_s"]["1"]) == 1
    assert result["learner_updates"]["1"] == 0  # collect-only: the learner never trained
    assert result["transitions_lost"]["1"] == 0


SOAK_GROWTH_BOUND_PCT = 5.0
"""Per process, replay pages subtracted, over the ~60 s measured: 20 MB of a ~400 MB learner.
Measured: learner -0.4 %, actor +0.04 % over 108 s (loaded 2-core box, ~2 updates/s); a leak
of what one SAC update allocates (graphs, batch copies: MBs) breaks it within the window."""


def test_soak_bounds_the_memory_growth_of_learner_and_actor(tmp_path):
    result = run_bench(
        ["soak", "--minutes", "1.5", "--warmup-s", "30", "--actors", "1", *TINY, *SMALL_MODEL],
        tmp_path,
        timeout_s=1200.0,
    )
    processes = result["processes"]
    assert set(processes) == {"learner", "actor-0"}
    for p in processes.values():
        assert p["rss_start_kb"] > 0 and p["rss_end_kb"] > 0 and p["pid"] > 0
        assert "growth_pct" in p and "growth_pct_replay_adjusted" in p
    learner = processes["learner"]
    assert learner["replay_expected_end_kb"] >= 0 and "replay_resident_end_kb" in learner
    assert not result["replay_wrapped"] and result["goal"]
    assert result["learner_updates"]["end"] > 0
    assert result["first_sample_s"] >= 30.0 and result["measured_minutes"] >= 0.99
    # Enough updates between the samples that a per-update leak would show.
    assert result["learner_updates"]["end"] - result["learner_updates"]["start"] >= 30, result
    for name, p in processes.items():
        assert p["growth_pct_replay_adjusted"] <= SOAK_GROWTH_BOUND_PCT, (name, p)


def test_bench_drive_prints_its_json_last_and_a_summary_under_it(tmp_path):
    pytest.importorskip("onnxruntime")
    result = run_bench(["drive", "--scans", "20", "--rate-hz", "20", "--lockstep", "2"], tmp_path)
    lock = result["lockstep"]
    assert lock["tasks"] == 2 and result["scans"] == 20
    # An untrained checkpoint's loop: ONNX rounding does not move it off evaluate's outcome.
    assert lock["same_outcome_as_evaluate"] == 2 and lock["equal_to_evaluate"] <= 2
    err = (tmp_path / "stderr.log").read_text().strip().splitlines()
    assert err[-1].startswith("bench drive (b0, step 0): ") and "lock-step: 2/2" in err[-1]
