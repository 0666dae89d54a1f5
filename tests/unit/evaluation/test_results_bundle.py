"""`collect`: a run's small outputs, with a policy-only final checkpoint that evaluate can load."""

import json

import pytest
import torch

from dclpp_dist.cli import main
from dclpp_dist.config import load_config
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.evaluate import load_for_evaluation
from dclpp_dist.evaluation.results_bundle import collect_run
from dclpp_dist.learning.checkpoint import save_checkpoint
from dclpp_dist.learning.learner import Learner
from dclpp_dist.runtime import wiring
from dclpp_dist.runtime.run_lock import lock_run_dir

TINY = [
    "model.encoder_channels=[8]",
    "model.hidden_width=16",
    "model.n_hidden_layers=1",
    "run.env_steps=3000",
]


def _fake_run(run_dir, steps=(1000, 2000)):
    cfg = load_config([], TINY).checked()
    learner = Learner(cfg.model, cfg.sac, "b0")
    wiring.write_run_config(cfg, run_dir)
    wiring.append_run_log(run_dir, "start", env_steps=0, updates=0)
    for n in steps:
        w = learner.policy_weights()
        path = save_checkpoint(
            run_dir,
            n,
            {
                "policy": {k: torch.from_numpy(a) for k, a in w.arrays.items()},
                "policy_version": w.version,
                "motion_lambda": w.motion_lambda,
                "variant": "b0",
                "config": cfg.to_dict(),
                "episodes": 7,
                "counters": {"env_steps": n + 3, "wall_time_s": 12.5},
                "learner": learner.state_dict(),
                "health": learner.health(),
            },
        )
        path.with_suffix(".health.json").write_text(json.dumps(learner.health()))
        path.with_suffix(".eval.json").write_text("{}")
    (run_dir / "replay").mkdir()
    (run_dir / "replay" / "big.memmap").write_bytes(b"x" * 1000)
    return cfg


def test_collect_copies_small_outputs_and_a_loadable_policy(tmp_path):
    run_dir, out = tmp_path / "b0_s1", tmp_path / "results" / "b0_s1"
    _fake_run(run_dir)
    info = collect_run(run_dir, out)
    assert info["status"] == "stopped at 2000 of 3000 env steps"
    assert info["env_steps_exact"] == 2003 and info["wall_time_s"] == 12.5
    assert info["sessions"] == 1 and info["commits"]
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert names == [
        "step_000001000.eval.json",
        "step_000001000.health.json",
        "step_000002000.eval.json",
        "step_000002000.health.json",
        "step_000002000.pt",
    ]
    assert not (out / "replay").exists()
    assert (out / "config.json").is_file() and (out / "run_log.jsonl").is_file()
    policy = out / "checkpoints" / "step_000002000.pt"
    full = run_dir / "checkpoints" / "step_000002000.pt"
    assert policy.stat().st_size < full.stat().st_size / 2  # no optimiser state
    loaded = load_for_evaluation(policy)
    assert loaded.meta["env_steps"] == 2000 and loaded.meta["variant"] == "b0"
    # A second collect replaces the copy: one policy file only.
    _fake_run(tmp_path / "b0_s1b", steps=(3000,))
    collect_run(tmp_path / "b0_s1b", out)
    assert sorted(p.name for p in (out / "checkpoints").glob("*.pt")) == ["step_000003000.pt"]
    assert json.loads((out / "run_info.json").read_text())["status"] == "finished"


def test_a_run_collected_while_its_learner_trains_reads_running_not_stopped(tmp_path):
    run_dir = tmp_path / "b0_s1"
    _fake_run(run_dir)
    with lock_run_dir(run_dir):  # what `train` holds for its whole life
        info = collect_run(run_dir, tmp_path / "results" / "b0_s1")
    assert info["status"].startswith("running (pid ")
    assert info["status"].endswith("): at 2000 of 3000 env steps")
    # Once the learner is gone, the same directory reads as stopped again.
    assert collect_run(run_dir, tmp_path / "results" / "b0_s1")["status"] == (
        "stopped at 2000 of 3000 env steps"
    )


def test_collect_mistakes_are_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError):
        collect_run(tmp_path / "empty", tmp_path / "out")
    assert main(["collect", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert main(["collect", str(tmp_path / "empty"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("dclpp-dist: error:") for line in err)


def test_a_run_that_stopped_before_its_first_checkpoint_is_collected_from_its_log(tmp_path):
    run_dir, out = tmp_path / "b0_s2", tmp_path / "results" / "b0_s2"
    cfg = load_config([], TINY).checked()
    wiring.write_run_config(cfg, run_dir)
    wiring.append_run_log(run_dir, "start", env_steps=0, updates=0)
    wiring.append_run_log(
        run_dir,
        "failed",
        env_steps=2029,
        updates=2000,
        wall_time_s=61.5,
        reason="training stopped: non-finite loss loss_qvalue after 2000 updates",
    )
    (run_dir / "logs" / "train").mkdir(parents=True)
    (run_dir / "logs" / "train" / "loss.csv").write_text("step,value\n100,1.0\n")
    (run_dir / "replay").mkdir()
    (run_dir / "replay" / "big.memmap").write_bytes(b"x" * 1000)
    info = collect_run(run_dir, out)
    assert (
        info["status"] == "failed: training stopped: non-finite loss loss_qvalue after 2000 updates"
    )
    assert info["env_steps"] == 2029 and info["updates"] == 2000 and info["wall_time_s"] == 61.5
    assert info["variant"] == cfg.observation.variant and info["run_seed"] == cfg.run.seed
    assert sorted(p.name for p in out.iterdir()) == [
        "config.json",
        "logs",
        "run_info.json",
        "run_log.jsonl",
    ]
    assert (out / "logs" / "train" / "loss.csv").is_file()
    assert json.loads((out / "run_info.json").read_text()) == info
