"""`dclpp-dist bench scaling` and `bench soak` as real processes with tiny budgets: JSON last."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest

from tests.runtime_helpers import TINY, child_env

pytestmark = pytest.mark.slow


def run_bench(args: list[str], tmp_path, timeout_s: float = 150.0) -> dict:
    """`python -m dclpp_dist bench ARGS` in its own process group; the last stdout line as JSON."""
    err_path = tmp_path / "stderr.log"
    with open(err_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "dclpp_dist", "bench", *args],
                                stdout=subprocess.PIPE, stderr=err, text=True, env=child_env(),
                                start_new_session=True)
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
    result = run_bench(["scaling", "--actors", "1", "--seconds", "5", "--warmup", "2", *TINY],
                       tmp_path)
    for key in ("actors", "env_steps_per_s", "per_actor_steps_per_s", "efficiency",
                "free_cores", "goal", "variant", "seconds"):
        assert key in result
    assert result["actors"] == [1] and result["seconds"] == 5.0
    assert result["env_steps_per_s"]["1"] > 0
    assert len(result["per_actor_steps_per_s"]["1"]) == 1
    assert result["learner_updates"]["1"] == 0  # collect-only: the learner never trained
    assert result["transitions_lost"]["1"] == 0


def test_soak_reports_rss_of_learner_and_actor(tmp_path):
    result = run_bench(["soak", "--minutes", "0.3", "--actors", "1", *TINY], tmp_path)
    processes = result["processes"]
    assert set(processes) == {"learner", "actor-0"}
    for p in processes.values():
        assert p["rss_start_kb"] > 0 and p["rss_end_kb"] > 0 and p["pid"] > 0
        assert "growth_pct" in p and "growth_pct_replay_adjusted" in p
    learner = processes["learner"]
    assert learner["replay_expected_end_kb"] >= 0 and "replay_resident_end_kb" in learner
    assert not result["replay_wrapped"] and result["goal"]
    assert result["learner_updates"]["end"] > 0
