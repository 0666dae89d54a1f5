"""The grid's Slurm batch scripts as text, and their submission with a fake sbatch (no Slurm)."""

import subprocess

import pytest

from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.experiment import Grid, plan
from dclpp_dist.evaluation.slurm_scripts import (
    SlurmOptions,
    array_script,
    report_script,
    slurm_time_s,
)
from dclpp_dist.evaluation.slurm_submit import parse_job_id, submit_grid

GRID = Grid(variants=("e3", "b0"), seeds=(1,), env_steps=2000, actors=2, tasks=5)


def fake_checkpoint(run_dir, env_steps):
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    (run_dir / "checkpoints" / f"step_{env_steps:09d}.pt").write_bytes(b"fake")


def runs(root):
    return [a for a in plan(GRID, root) if a.kind in ("train", "resume")]


@pytest.mark.parametrize(
    "text, seconds",
    [("30", 1800), ("5:30", 330), ("1:00:00", 3600), ("2-0", 172800), ("1-02:03:04", 93784)],
)
def test_slurm_time_formats(text, seconds):
    assert slurm_time_s(text) == seconds


def test_bad_options_are_named_together():
    with pytest.raises(UserError) as err:
        SlurmOptions(
            time="1", signal_lead_s=300, sbatch_args=("qos=long",), partition="a b"
        ).check()
    text = str(err.value)
    assert "--time 1" in text and "--sbatch-arg 'qos=long'" in text and "--partition" in text
    with pytest.raises(UserError):
        slurm_time_s("one hour")


def test_array_script_one_task_per_run_with_requeue_and_signal(tmp_path):
    opts = SlurmOptions(
        partition="gpu",
        time="1-00:00:00",
        gpus_per_run=1,
        sbatch_args=("--account=proj",),
        signal_lead_s=120,
    )
    text = array_script(GRID, runs(tmp_path), opts, tmp_path, tmp_path, actors=2, python="/py")
    assert text.startswith("#!/bin/bash\n")
    for line in (
        "#SBATCH --array=0-1",
        "#SBATCH --cpus-per-task=3",  # two actors + the learner
        "#SBATCH --gres=gpu:1",
        "#SBATCH --partition=gpu",
        "#SBATCH --time=1-00:00:00",
        "#SBATCH --requeue",
        "#SBATCH --signal=B:TERM@120",
        "#SBATCH --account=proj",
    ):
        assert line in text.splitlines(), line
    assert f"0) RUN=e3_seed1 RUN_DIR={tmp_path / 'e3_seed1'}" in text
    assert f"1) RUN=b0_seed1 RUN_DIR={tmp_path / 'b0_seed1'}" in text
    assert "--auto-resume" in text and "--device cuda" in text and "PY=/py" in text
    # Its own array task, never the whole array.
    assert 'TASK="${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"' in text
    assert 'scontrol requeue "$TASK"' in text and "JobState=RUNNING" in text


def test_array_script_is_valid_bash(tmp_path):
    text = array_script(GRID, runs(tmp_path), SlurmOptions(), tmp_path, tmp_path, actors=1)
    path = tmp_path / "a.sbatch"
    path.write_text(text)
    assert subprocess.run(["bash", "-n", str(path)]).returncode == 0
    # Outside Slurm it refuses to run at all.
    proc = subprocess.run(["bash", str(path)], capture_output=True, text=True)
    assert proc.returncode == 2 and "no run for array task" in proc.stderr


def test_report_script_evaluates_and_reports_without_training(tmp_path):
    text = report_script(GRID, SlurmOptions(), tmp_path, tmp_path, actors=2, python="/py")
    assert "experiment --skip-training" in text and "--variants e3,b0" in text
    assert "--requeue" not in text


def test_submit_skips_finished_runs_and_chains_the_report(tmp_path):
    fake_checkpoint(tmp_path / "e3_seed1", 2000)  # finished
    fake_checkpoint(tmp_path / "b0_seed1", 1000)  # interrupted
    calls = []

    def submit(script, *options):
        calls.append((script.name, options))
        return str(40 + len(calls))

    said = []
    summary = submit_grid(GRID, tmp_path, SlurmOptions(), 2, say=said.append, submit=submit)
    assert calls == [
        ("train_array.sbatch", ()),
        ("report.sbatch", ("--dependency=afterany:41",)),
    ]
    assert summary["array_job"] == "41" and summary["report_job"] == "42"
    assert summary["runs"] == [str(tmp_path / "b0_seed1")]
    text = (tmp_path / "slurm" / "train_array.sbatch").read_text()
    assert "#SBATCH --array=0\n" in text and "e3_seed1" not in text
    assert (tmp_path / "slurm" / "submissions.jsonl").is_file()


def test_dry_run_prints_and_submits_nothing(tmp_path):
    said = []

    def submit(*_):
        raise AssertionError("dry run submitted")

    summary = submit_grid(GRID, tmp_path, SlurmOptions(), 2, True, said.append, submit=submit)
    assert summary["array_job"] is None
    assert any("#SBATCH --array=0-1" in s for s in said)


def test_all_finished_submits_only_the_report(tmp_path):
    for run in ("e3_seed1", "b0_seed1"):
        fake_checkpoint(tmp_path / run, 2000)
    calls = []
    submit_grid(
        GRID,
        tmp_path,
        SlurmOptions(),
        2,
        say=lambda _: None,
        submit=lambda s, *o: calls.append(s.name) or "7",
    )
    assert calls == ["report.sbatch"]


@pytest.mark.parametrize("out, job", [("123\n", "123"), ("77;cluster\n", "77")])
def test_parse_job_id(out, job):
    assert parse_job_id(out) == job


def test_parse_job_id_refuses_noise():
    with pytest.raises(UserError):
        parse_job_id("sbatch: error: something")
