"""Experiment grid: the planner on fake run directories, train command lines, resumable execution."""

import json
import sys

import pytest

from dclpp_dist.cli import main
from dclpp_dist.evaluation import experiment
from dclpp_dist.evaluation.experiment import Grid, plan, run_grid, run_trainings, train_command

GRID = Grid(
    variants=("e3", "b0"),
    seeds=(1, 2),
    env_steps=1000,
    actors=3,
    tasks=4,
    overrides=("scenario.max_steps=50",),
)


def fake_checkpoint(run_dir, env_steps):
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_dir / "checkpoints" / f"step_{env_steps:09d}.pt").write_bytes(b"fake")


def test_plan_trains_resumes_and_skips_by_the_newest_checkpoint(tmp_path):
    fake_checkpoint(tmp_path / "e3_seed1", 1000)  # finished
    fake_checkpoint(tmp_path / "e3_seed2", 500)  # interrupted
    fake_checkpoint(tmp_path / "b0_seed1", 500)
    fake_checkpoint(tmp_path / "b0_seed1", 1050)  # finished past the target
    (tmp_path / "b0_seed2").mkdir()  # started, no checkpoint yet
    (tmp_path / "b0_seed2" / "checkpoints" / ".tmp-x.pt").parent.mkdir()
    (tmp_path / "b0_seed2" / "checkpoints" / ".tmp-x.pt").write_bytes(b"partial")
    actions = plan(GRID, tmp_path)
    assert [(a.kind, a.run_id) for a in actions[:-1]] == [
        ("skip", "e3_seed1"),
        ("resume", "e3_seed2"),
        ("skip", "b0_seed1"),
        ("train", "b0_seed2"),
        ("evaluate", "e3_seed1"),
        ("evaluate", "e3_seed2"),
        ("evaluate", "b0_seed1"),
        ("evaluate", "b0_seed2"),
    ]
    report = actions[-1]
    assert report.kind == "report"
    assert report.run_dir == tmp_path / "report"
    assert report.run_dirs == tuple(
        tmp_path / n for n in ("e3_seed1", "e3_seed2", "b0_seed1", "b0_seed2")
    )
    assert "500 of 1000" in actions[1].reason


def test_plan_of_an_empty_root_trains_everything(tmp_path):
    kinds = [a.kind for a in plan(GRID, tmp_path / "new")]
    assert kinds == ["train"] * 4 + ["evaluate"] * 4 + ["report"]


def test_train_command_lines(tmp_path):
    fresh = next(a for a in plan(GRID, tmp_path) if a.run_id == "e3_seed2")
    cmd = train_command(fresh, GRID, port=7001, python="py")
    assert cmd[:4] == ["py", "-m", "dclpp_dist", "train"]
    flags = " ".join(cmd[4:])
    assert "--variant e3" in flags and "--run-id e3_seed2" in flags
    assert f"--run-dir {tmp_path / 'e3_seed2'}" in flags and "--resume" not in flags
    assert "--listen tcp/127.0.0.1:7001" in flags and "--actors 3" in flags
    assert "--env-steps 1000" in flags and "--device" not in flags
    # The grid's seed is the last --set, so a user's run.seed cannot override it.
    sets = [cmd[i + 1] for i, c in enumerate(cmd) if c == "--set"]
    assert sets == ["scenario.max_steps=50", "run.seed=2"]
    fake_checkpoint(tmp_path / "e3_seed2", 10)
    resume = next(a for a in plan(GRID, tmp_path) if a.run_id == "e3_seed2")
    rcmd = train_command(resume, GRID, port=7002)
    assert rcmd[rcmd.index("--resume") + 1] == str(tmp_path / "e3_seed2")
    assert "--run-dir" not in rcmd
    with pytest.raises(ValueError):
        train_command(plan(GRID, tmp_path)[-1], GRID, 1)


def _fake_trainer(monkeypatch, exit_codes):
    """train_command replaced by a tiny Python that writes the final checkpoint (or fails)."""
    launched = []

    def fake(action, grid, port, python=sys.executable):
        launched.append((action.kind, action.run_id, port))
        code = exit_codes.get(action.run_id, 0)
        ckpt = action.run_dir / "checkpoints" / f"step_{grid.env_steps:09d}.pt"
        log = action.run_dir / "run_log.jsonl"
        # A failing run writes the run log of a non-finite stop before its first checkpoint.
        events = (
            '{"event": "start", "env_steps": 0}\n'
            '{"event": "failed", "env_steps": 42, "reason": "training stopped: x"}\n'
        )
        script = (
            f"import pathlib, sys; print('training {action.run_id}');"
            f"p = pathlib.Path({str(ckpt)!r}); p.parent.mkdir(parents=True, exist_ok=True);"
            f"(p.write_bytes(b'x') if {code} == 0 else "
            f"pathlib.Path({str(log)!r}).write_text({events!r})); sys.exit({code})"
        )
        return [python, "-c", script]

    monkeypatch.setattr(experiment, "train_command", fake)
    monkeypatch.setattr(experiment, "POLL_S", 0.05)
    return launched


def test_trainings_run_k_at_once_and_a_rerun_skips_finished_ones(tmp_path, monkeypatch):
    launched = _fake_trainer(monkeypatch, {"b0_seed1": 3})
    codes = run_trainings(plan(GRID, tmp_path), GRID, parallel=2, say=lambda _l: None)
    assert codes == {
        tmp_path / n: (3 if n == "b0_seed1" else 0)
        for n in ("e3_seed1", "e3_seed2", "b0_seed1", "b0_seed2")
    }
    assert len(launched) == 4
    assert "training e3_seed1" in (tmp_path / "e3_seed1" / "train.log").read_text()
    again = plan(GRID, tmp_path)
    assert [(a.kind, a.run_id) for a in again[:4]] == [
        ("skip", "e3_seed1"),
        ("skip", "e3_seed2"),
        ("train", "b0_seed1"),
        ("skip", "b0_seed2"),
    ]


def test_run_grid_evaluates_runs_with_checkpoints_and_reports(tmp_path, monkeypatch):
    import dclpp_dist.evaluation.evaluate as ev
    import dclpp_dist.evaluation.report as rp

    _fake_trainer(monkeypatch, {"b0_seed2": 1})
    evaluated, reported = [], []
    monkeypatch.setattr(
        ev,
        "evaluate_run",
        lambda d, tasks, workers, progress: evaluated.append((d.name, tasks)) or [],
    )
    monkeypatch.setattr(
        rp,
        "make_report",
        lambda dirs, out: reported.append((dirs, out)) or {"table": "| table |\n"},
    )
    lines = []
    summary = run_grid(GRID, tmp_path, parallel=1, say=lines.append)
    assert evaluated == [("e3_seed1", 4), ("e3_seed2", 4), ("b0_seed1", 4)]
    assert summary["failed"] == [str(tmp_path / "b0_seed2")]
    # The failed run has no checkpoint but started: it is reported (as stopped), not evaluated.
    assert reported[0][1] == tmp_path / "report"
    assert [d.name for d in reported[0][0]] == ["e3_seed1", "e3_seed2", "b0_seed1", "b0_seed2"]
    assert any("b0_seed2 FAILED" in line for line in lines)
    assert any("no checkpoints" in line and "reported as stopped" in line for line in lines)


def test_cli_dry_run_and_bad_grid(tmp_path, capsys):
    fake_checkpoint(tmp_path / "b0_seed1", 100)
    code = main(
        [
            "experiment",
            "--variants",
            "b0,g2",
            "--seeds",
            "1",
            "--root",
            str(tmp_path),
            "--env-steps",
            "100",
            "--dry-run",
            "--json",
        ]
    )
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out.strip().splitlines()[-1])
    assert [p["kind"] for p in doc["plan"]] == ["skip", "train", "evaluate", "evaluate", "report"]
    assert "--variant g2" in out
    for argv in (["--variants", "b0,zz"], ["--seeds", "1,1"], ["--seeds", "x"]):
        with pytest.raises(SystemExit) as exc:
            main(["experiment", *argv, "--dry-run"])
        assert exc.value.code == 2
