"""`--auto-resume` (learner, train): continue a run whose directory holds a checkpoint, else start."""

import pytest
import torch

from dclpp_dist.cli import make_parser
from dclpp_dist.commands.runflags import resolve_auto_resume
from dclpp_dist.config import Config
from dclpp_dist.learning.checkpoint import save_checkpoint
from tests.unit.test_bad_input import run_cli


def fake_run(run_dir, variant="b0"):
    cfg = Config()
    save_checkpoint(
        run_dir,
        100,
        {
            "variant": variant,
            "config": cfg.to_dict(),
            "episodes": 1,
            "learner": {"w": torch.zeros(1)},
        },
    )
    return run_dir


def resolved(argv):
    args = make_parser().parse_args(argv)
    resolve_auto_resume(args)
    return args.resume


@pytest.mark.parametrize("command", ["learner", "train"])
def test_an_empty_or_missing_run_dir_starts_a_new_run(command, tmp_path, capsys):
    assert resolved([command, "--auto-resume", "--run-dir", str(tmp_path / "new")]) is None
    (tmp_path / "empty" / "checkpoints").mkdir(parents=True)
    assert resolved([command, "--auto-resume", "--run-dir", str(tmp_path / "empty")]) is None
    assert "starting a new run" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["learner", "train"])
def test_a_run_dir_with_a_checkpoint_is_resumed(command, tmp_path, capsys):
    run_dir = fake_run(tmp_path / "run")
    assert resolved([command, "--auto-resume", "--run-dir", str(run_dir)]) == str(run_dir)
    assert "continuing the run" in capsys.readouterr().err
    # Without the flag nothing changes: a plain start still refuses the run dir later on.
    assert resolved([command, "--run-dir", str(run_dir)]) is None


def test_the_run_dir_is_the_one_a_fresh_start_would_use(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    fake_run(tmp_path / "runs" / "exp7")
    assert resolved(["learner", "--auto-resume", "--run-id", "exp7"]) == "runs/exp7"
    assert resolved(["learner", "--auto-resume", "--run-id", "exp8"]) is None
    assert resolved(["learner", "--auto-resume", "--set", "run.run_dir=runs/exp7"]) == "runs/exp7"


def test_auto_resume_and_resume_together_is_one_line_and_exit_2(tmp_path):
    r = run_cli(["learner", "--auto-resume", "--resume", str(fake_run(tmp_path))])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "--auto-resume and --resume" in r.stderr


def test_serial_auto_resume_resolves_like_the_distributed_train(tmp_path):
    run_dir = fake_run(tmp_path / "run")
    assert resolved(["train", "--serial", "--auto-resume", "--run-dir", str(run_dir)]) == str(
        run_dir
    )
    assert (
        resolved(["train", "--serial", "--auto-resume", "--run-dir", str(tmp_path / "new")]) is None
    )


def test_auto_resume_checks_the_stored_run_like_resume(tmp_path):
    """Resuming goes through --resume's checks: a run of another variant is refused."""
    run_dir = fake_run(tmp_path / "run", variant="b0")
    r = run_cli(["train", "--auto-resume", "--run-dir", str(run_dir), "--variant", "g2"])
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("dclpp-dist: error: --resume") and "variant 'b0'" in r.stderr
