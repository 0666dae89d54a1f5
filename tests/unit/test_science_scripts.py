"""launch/science/: the evaluation loop plays only the protocol's 10k checkpoints, and stop.sh
stops a named run with SIGTERM (so that it writes its final checkpoint) and waits for it."""

import os
import signal
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _fake_science_dir(tmp_path):
    science = tmp_path / "science"
    (science / "venv" / "bin").mkdir(parents=True)
    (science / "logs").mkdir()
    (science / "CODE_SHA").write_text("abc\n")
    python = science / "venv" / "bin" / "python"
    # Records what it was asked to evaluate instead of evaluating it.
    python.write_text('#!/usr/bin/env bash\necho "$@" >> "$CALLS"\n')
    python.chmod(0o755)
    return science


def test_eval_loop_plays_unevaluated_grid_checkpoints_only(tmp_path):
    science = _fake_science_dir(tmp_path)
    ckpts = science / "runs" / "e3_s1" / "checkpoints"
    ckpts.mkdir(parents=True)
    for step in (10_000, 20_000, 30_000, 34_561, 200_000):
        (ckpts / f"step_{step:09d}.pt").write_bytes(b"")
    (ckpts / "step_000010000.eval.json").write_text("{}")  # already evaluated
    (science / "runs" / "empty").mkdir()
    other = science / "runs" / "b0_s1" / "checkpoints"
    other.mkdir(parents=True)
    (other / "step_000010000.pt").write_bytes(b"")  # left out by RUNS below
    calls = tmp_path / "calls"
    env = {
        **os.environ,
        "SCIENCE_DIR": str(science),
        "ITERATIONS": "1",
        "CALLS": str(calls),
        "RUNS": "empty e3_s1",
    }
    # The loop sleeps a minute after each round: stop it once the round is done.
    proc = subprocess.Popen(
        ["bash", str(ROOT / "launch/science/eval_loop.sh")], env=env, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if calls.is_file() and len(calls.read_text().splitlines()) >= 3:
                break
            time.sleep(0.1)
        time.sleep(0.5)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    evaluated = [line.split()[3] for line in calls.read_text().splitlines()]
    assert evaluated == [
        f"runs/e3_s1/checkpoints/step_{s:09d}.pt" for s in (20_000, 30_000, 200_000)
    ]
    assert all("--tasks 100 --workers 1" in line for line in calls.read_text().splitlines())


def test_stop_sh_sends_sigterm_to_the_named_run_only_and_waits(tmp_path):
    name = f"fake_run_{os.getpid()}"
    marker = tmp_path / "got_term"
    # A stand-in for `python -m dclpp_dist train --serial --resume runs/NAME` that records SIGTERM.
    script = f"trap 'touch {marker}; exit 0' TERM; while true; do sleep 0.1; done"
    target = subprocess.Popen(
        ["bash", "-c", script, f"dclpp_dist train --serial --resume runs/{name}"]
    )
    other = subprocess.Popen(
        ["bash", "-c", script, f"dclpp_dist train --serial --resume runs/{name}x"]
    )
    try:
        time.sleep(0.5)
        r = subprocess.run(
            ["bash", str(ROOT / "launch/science/stop.sh"), name],
            capture_output=True,
            text=True,
            timeout=30,
            env={**os.environ, "WAIT_S": "10"},
        )
        assert r.returncode == 0, r.stderr
        assert "stopped 1 run(s)" in r.stdout
        assert marker.is_file() and target.wait(timeout=5) == 0  # stop.sh saw it a zombie
        assert other.poll() is None  # a run whose name only starts with NAME is left alone
    finally:
        for p in (target, other):
            if p.poll() is None:
                p.kill()
                p.wait(timeout=5)
    r = subprocess.run(
        ["bash", str(ROOT / "launch/science/stop.sh"), name],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 0 and "no science run is training" in r.stdout
