"""Every user mistake is one clear line on stderr and exit code 2, checked before anything starts."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dclpp_dist.config import Config
from dclpp_dist.learning.checkpoint import save_checkpoint

ZENOH_CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "zenoh"
"""Shipped with the password CHANGE-ME and a dictionary in /etc/dclpp: unusable as shipped."""

CASES = [
    (["train", "--variant", "zz"], "unknown variant"),
    (["train", "--actors", "0"], "positive integer"),
    (["train", "--env-steps", "-3"], "positive integer"),
    (["train", "--set", "sac.batch_size=-5"], "sac.batch_size must be >= 1"),
    (["train", "--set", "run.actors=0"], "run.actors must be >= 1"),
    (["train", "--set", "nosuch.key=1"], "unknown section"),
    (["train", "--set", "sac.nosuch=1"], "unknown key"),
    (["train", "--set", "sac.gamma=abc"], "expected a number"),
    (["train", "--config", "/nonexistent/c.yaml"], "config file not found"),
    (["train", "--resume", "/nonexistent/run"], "no such run directory"),
    (["train", "--listen", "bogus"], "expected PROTO/HOST:PORT"),
    (["learner", "--device", "tpu"], "sac.device"),
    (["actor", "--actor-id-base", "-1"], "--actor-id-base"),
    (["train", "--zenoh-config", "/nonexistent.json5"], "zenoh_config"),
    (["learner", "--threads", "0"], "positive integer"),
    (["train", "--set", "replay.utd_error_buffer_updates=0"], "utd_error_buffer_updates"),
    (
        ["actor", "--zenoh-config", str(ZENOH_CONFIGS / "actor.json5")],
        "the password of user 'dclpp-actor' is still 'CHANGE-ME'",
    ),
    (
        ["learner", "--zenoh-config", str(ZENOH_CONFIGS / "learner.json5")],
        "the password of user 'dclpp-learner' is still 'CHANGE-ME'",
    ),
    (
        [
            "router",
            "--listen",
            "tcp/127.0.0.1:1",
            "--zenoh-config",
            str(ZENOH_CONFIGS / "router-acl.json5"),
        ],
        "cannot read its user dictionary",
    ),
]


def run_cli(args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "dclpp_dist", *args], capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.parametrize("args,message", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_user_error_is_one_line_and_exit_2(args, message):
    r = run_cli(args)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert message in lines[0]


def _fake_run(tmp_path, variant):
    cfg = Config()
    save_checkpoint(
        tmp_path,
        100,
        {
            "variant": variant,
            "config": cfg.to_dict(),
            "episodes": 1,
            "learner": {"w": torch.zeros(1)},
        },
    )
    return tmp_path


def test_resume_with_another_variant_is_refused(tmp_path):
    run_dir = _fake_run(tmp_path, "b0")
    r = run_cli(["train", "--resume", str(run_dir), "--variant", "g2"])
    assert r.returncode == 2 and "variant" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_fresh_run_never_overwrites_an_existing_one(tmp_path):
    run_dir = _fake_run(tmp_path, "b0")
    r = run_cli(["train", "--run-dir", str(run_dir)])
    assert r.returncode == 2 and "--resume" in r.stderr
