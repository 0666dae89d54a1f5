import csv
import json
import subprocess
import sys

import pytest

from dclpp_dist.config import Config
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.eval_results import write_eval_results
from dclpp_dist.evaluation.metrics import summarize_episodes
from dclpp_dist.evaluation.report import (
    make_report,
    markdown_table,
    paired_table,
    per_task_table,
    table_rows,
)
from dclpp_dist.evaluation.runs import load_runs

# Final successes match the paper's Table I rows for E3 and B0; earlier checkpoints are lower.
SUCCESS = {
    ("e3", 1): (20, 30, 42),
    ("e3", 3): (25, 35, 42),
    ("b0", 1): (30, 50, 64),
    ("b0", 3): (40, 60, 76),
}
STEPS = (10_000, 20_000, 30_000)


def episodes(n_success, n=100):
    out = []
    for i in range(n):
        limit = 1.0 if i < 33 else 2.0 if i < 66 else 3.0
        out.append(
            {
                "task_seed": 4_000_001 + i,
                "speed_limit_mps": limit,
                "steps": 150,
                "time_s": 15.0,
                "path_length_m": 11.0,
                "arrived": i < n_success,
                "collided": False,
                "left_world": False,
                "truncated": i >= n_success,
            }
        )
    return out


def write_run(run_dir, variant, seed, successes, steps=STEPS):
    (run_dir / "checkpoints").mkdir(parents=True)
    for env_steps, n_success in zip(steps, successes):
        ckpt = run_dir / "checkpoints" / f"step_{env_steps:09d}.pt"
        write_eval_results(
            ckpt,
            {"env_steps": env_steps, "variant": variant, "run_seed": seed},
            episodes(n_success),
        )
    return run_dir


@pytest.fixture()
def runs(tmp_path):
    # Directory names deliberately say nothing: variant and seed must come from the files.
    return [
        write_run(tmp_path / f"run{i}", v, s, succ)
        for i, ((v, s), succ) in enumerate(SUCCESS.items())
    ]


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "dclpp_dist", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_table_rows_use_final_checkpoint_of_every_seed(runs):
    rows = {r["variant"]: r for r in table_rows(load_runs(runs))}
    assert list(rows) == ["e3", "b0"]  # the package's variant order, not the argument order
    assert rows["b0"]["seeds"] == {1: 64.0, 3: 76.0}
    assert rows["b0"]["mean"] == pytest.approx(70.0)
    # Two seeds: no t interval (one degree of freedom), the range instead.
    assert rows["b0"]["ci_low"] is None and rows["b0"]["ci_high"] is None
    assert rows["b0"]["summary"].describe() == "70.0 (range 64.0–76.0)"
    # Wilson 95 % for 64 of 100: [54.2, 72.7] (Newcombe 1998's formula, hand-checked).
    assert rows["b0"]["wilson"][1] == pytest.approx((54.24, 72.73), abs=0.01)
    assert rows["b0"]["last5"][1] == (pytest.approx((30 + 50 + 64) / 3), 3)
    assert rows["e3"]["seeds"] == {1: 42.0, 3: 42.0}
    assert rows["e3"]["n_seeds"] == 2 and rows["e3"]["final_env_steps"] == [30_000]


def test_three_seeds_give_a_t_interval(tmp_path, runs):
    third = write_run(tmp_path / "b0_s5", "b0", 5, (10, 20, 70))
    row = {r["variant"]: r for r in table_rows(load_runs([*runs, third]))}["b0"]
    # mean 70, sd 6, n 3: half width = t(0.975, 2) * 6 / sqrt(3) = 4.302653 * 3.4641016
    assert row["mean"] == pytest.approx(70.0)
    assert row["ci_high"] - 70.0 == pytest.approx(14.905, abs=1e-3)


def test_markdown_table_lines(runs):
    table = markdown_table(table_rows(load_runs(runs)))
    lines = table.strip().splitlines()
    assert lines[0] == (
        "| Arm | Seed 1 | Seed 3 | Across seeds | Last 5 (mean) | n seeds | Env steps |"
    )
    assert lines[2] == (
        "| Range (E3) | 42.0 [32.8, 51.8] | 42.0 [32.8, 51.8] | 42.0 (range 42.0–42.0) "
        "| 32.3 (of 3) | 2 | 30,000 |"
    )
    assert lines[3] == (
        "| Clearance (B0) | 64.0 [54.2, 72.7] | 76.0 [66.8, 83.3] | 70.0 (range 64.0–76.0) "
        "| 53.3 (of 3) | 2 | 30,000 |"
    )
    assert len(lines) == 4


def test_seed_missing_from_one_variant_and_single_seed(tmp_path, runs):
    extra = write_run(tmp_path / "g2_seed7", "g2", 7, (50, 70), steps=(10_000, 20_000))
    table = markdown_table(table_rows(load_runs([*runs, extra])))
    assert (
        "| Oracle motion (G2) | — | — | 70.0 [60.4, 78.1] | 70.0 (1 seed) | 60.0 (of 2) | 1 |"
        in table
    )
    assert "| Range (E3) | 42.0 [32.8, 51.8] | 42.0 [32.8, 51.8] | — |" in table


def test_make_report_writes_png_markdown_csv(tmp_path, runs):
    import matplotlib.image

    out = tmp_path / "report"
    result = make_report(runs, out)
    png = out / "success_curves.png"
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    height, width = matplotlib.image.imread(png).shape[:2]
    assert (width, height) == (1200, 750)
    md = (out / "results.md").read_text()
    assert result["table"] in md and "none was dropped" in md and "Wilson" in md
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert len(rows) == 4 * 3
    finals = [r for r in rows if r["is_final"] == "True"]
    assert sorted((r["variant"], r["run_seed"], float(r["success_rate"])) for r in finals) == [
        ("b0", "1", 0.64),
        ("b0", "3", 0.76),
        ("e3", "1", 0.42),
        ("e3", "3", 0.42),
    ]


def test_same_run_twice_is_an_error(runs):
    with pytest.raises(UserError, match="give each run once"):
        load_runs([runs[0], runs[0]])


def test_cli_report_prints_table(tmp_path, runs):
    r = run_cli("report", *runs, "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert "| Clearance (B0) | 64.0 [54.2, 72.7] | 76.0 [66.8, 83.3] | 70.0 (range" in r.stdout
    assert (tmp_path / "out" / "success_curves.png").is_file()


def test_cli_missing_run_dir_is_one_line_exit_2(tmp_path):
    r = run_cli("report", tmp_path / "nope", "--out", tmp_path / "out")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "run directory not found" in r.stderr


def test_cli_run_without_evaluations_is_one_line_exit_2(tmp_path):
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    r = run_cli("report", tmp_path / "run", "--out", tmp_path / "out")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "dclpp-dist evaluate" in r.stderr


def test_cli_run_with_checkpoints_but_no_evaluation_says_to_evaluate_it(tmp_path):
    # `train --env-steps 1500` leaves one checkpoint off the 10k grid; today's report drew an
    # empty plot and exited 0. It must say what to do, in one line, and exit non-zero.
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints" / "step_000001500.pt").write_bytes(b"")
    (run / "config.json").write_text(json.dumps(Config().to_dict()))
    _log(run, {"event": "start", "env_steps": 0}, {"event": "stop", "env_steps": 1500})
    r = run_cli("report", run, "--out", tmp_path / "out")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert f"run `dclpp-dist evaluate {run}` first" in r.stderr
    assert not (tmp_path / "out" / "success_curves.png").exists()


def test_cli_corrupt_evaluation_is_one_line_exit_2(tmp_path, runs):
    (runs[0] / "checkpoints" / "step_000010000.eval.json").write_text("{truncated")
    r = run_cli("report", *runs, "--out", tmp_path / "out")
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "not a readable" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_without_run_dir_is_usage_error():
    r = run_cli("report")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0


def _with_config(run_dir, sac=None, **model):
    cfg = Config().to_dict()
    cfg["model"].update(model)
    cfg["sac"].update(sac or {})
    (run_dir / "config.json").write_text(json.dumps(cfg))
    return run_dir


def test_critic_gradient_clip_is_an_arm_of_its_own(tmp_path):
    clip = _with_config(
        write_run(tmp_path / "a", "b0", 1, [10, 40]),
        sac={"critic_max_grad_norm": 1000.0},
        reciprocal_floor_m=1e-8,
    )
    both = _with_config(
        write_run(tmp_path / "b", "b0", 2, [10, 40]),
        sac={"critic_max_grad_norm": 1000.0},
        reciprocal_floor_m=0.05,
    )
    default = _with_config(write_run(tmp_path / "c", "b0", 1, [0, 0]))
    runs = load_runs([clip, both, default])
    assert sorted(r.arm for r in runs) == [
        "b0",
        "b0+floor=0.05+gradclip=1000",
        "b0+paper-exact+gradclip=1000",
    ]
    rows = {r["arm"]: r for r in table_rows(runs)}
    assert (
        rows["b0+paper-exact+gradclip=1000"]["label"]
        == "Clearance (B0), paper-exact ε = 1e-8, critic grad-norm clip 1000"
    )
    assert (
        rows["b0+floor=0.05+gradclip=1000"]["label"]
        == "Clearance (B0), floor 0.05 m, critic grad-norm clip 1000"
    )


def test_deliberate_option_makes_an_arm_of_its_own_and_collapse_is_flagged(tmp_path):
    faithful = _with_config(write_run(tmp_path / "a", "b0", 1, [48, 5, 0]), reciprocal_floor_m=1e-8)
    floor = _with_config(write_run(tmp_path / "b", "b0", 1, [48, 55, 64]))
    e3 = write_run(tmp_path / "c", "e3", 1, [40, 50, 59])
    health = faithful / "checkpoints" / "step_000010000.health.json"
    health.write_text(json.dumps({"critic_optim_nonfinite": 1.0}))
    runs = load_runs([faithful, floor, e3])
    assert [r.arm for r in runs] == ["e3", "b0", "b0+paper-exact"]
    rows = {r["arm"]: r for r in table_rows(runs)}
    assert rows["b0+paper-exact"]["collapsed_seeds"] == [1] and rows["b0"]["collapsed_seeds"] == []
    assert rows["b0+paper-exact"]["label"] == "Clearance (B0), paper-exact ε = 1e-8"
    faithful_run = [r for r in runs if r.arm == "b0+paper-exact"][0]
    assert faithful_run.verdict.collapsed_at_env_steps == 20_000
    assert faithful_run.verdict.critic_frozen_at_env_steps == 10_000
    assert faithful_run.status == "stopped at 30,000 of 200,000 env steps"
    out = make_report([faithful, floor, e3], tmp_path / "out")
    md = out["markdown"].read_text()
    assert "0.0 [0.0, 3.7] †" in md and "Collapsed (†" in md
    assert "critic: optimiser state non-finite in 1 element(s) from 10,000" in md
    assert "| 20,000 | 50.0 (1) | 55.0 (1) | 5.0 (1) |" in md


def test_a_run_that_learned_is_not_marked_although_its_alpha_overflowed(tmp_path):
    # Faithful B0 seed 2 at 30k: 0 / 56 / 59 % with alpha's Adam state non-finite from 10k.
    learned = _with_config(write_run(tmp_path / "a", "b0", 2, [0, 56, 59]), reciprocal_floor_m=1e-8)
    for steps in (10_000, 20_000, 30_000):
        (learned / "checkpoints" / f"step_{steps:09d}.health.json").write_text(
            json.dumps({"critic_optim_nonfinite": 1.0, "critic_optim_nonfinite_encoding": 1.0})
        )
    (run,) = load_runs([learned])
    assert not run.verdict.collapsed
    out = make_report([learned], tmp_path / "out")
    md = out["markdown"].read_text()
    assert "†" not in out["table"] and "Collapsed (†" not in md
    assert "| 59.0 [49.2, 68.1] |" in out["table"]
    assert (
        "alpha's optimiser state overflowed (1 element(s)) from 10,000 env steps; the rest "
        "of the critic finite"
    ) in md


def test_baselines_and_density_enter_the_report(tmp_path, runs):
    doc = {"agent": "pid_expert", "n_tasks": 100, "metrics": summarize_episodes(episodes(59))}
    path = tmp_path / "pid.json"
    path.write_text(json.dumps(doc))
    density = {
        "area_fraction": 0.026,
        "mean_free_path_m": 23.4,
        "n_obstacles": 20,
        "world_size_m": 20.0,
        "n_tasks": 100,
    }
    md = make_report(runs, tmp_path / "out", [path], lambda scenario: density)[
        "markdown"
    ].read_text()
    assert "PID expert (no obstacle avoidance) | 59.0 |" in md
    assert "area fraction 2.6 %, mean free path 23.4 m" in md
    bad = tmp_path / "bad.json"
    bad.write_text("{}")
    with pytest.raises(UserError):
        make_report(runs, tmp_path / "out2", [bad])


def _log(run_dir, *events):
    with open(run_dir / "run_log.jsonl", "a") as f:
        for e in events:
            f.write(json.dumps(e) + "\n")
    return run_dir


REASON = (
    "training stopped: non-finite critic optimiser state exp_avg_sq "
    "encoders.0.encoding.alpha (1 of 1 element(s)) after 5000 updates; last good "
    "checkpoint: none"
)


def test_a_run_stopped_before_its_first_checkpoint_is_reported_but_in_no_mean(tmp_path, runs):
    died = tmp_path / "died"
    died.mkdir()
    cfg = Config().to_dict()
    cfg["observation"]["variant"], cfg["run"]["seed"] = "b0", 2
    (died / "config.json").write_text(json.dumps(cfg))
    _log(
        died,
        {"event": "start", "env_steps": 0, "updates": 0},
        {"event": "failed", "env_steps": 5029, "updates": 5000, "reason": REASON},
    )
    loaded = load_runs([*runs, died])
    rows = {r["variant"]: r for r in table_rows(loaded)}
    assert rows["b0"]["seeds"] == {1: 64.0, 3: 76.0} and rows["b0"]["n_seeds"] == 2
    assert rows["b0"]["mean"] == pytest.approx(70.0)  # the stopped seed is in no mean
    assert rows["b0"]["unevaluated_seeds"] == [2] and rows["b0"]["collapsed_seeds"] == []
    assert rows["b0"]["diagnosed_seeds"] == [2]  # the stop is a diagnostic, not an outcome
    table = markdown_table(table_rows(loaded))
    assert "| Clearance (B0) | 64.0 [54.2, 72.7] | no checkpoint | 76.0 [66.8, 83.3] |" in table
    assert "| Range (E3) | 42.0 [32.8, 51.8] | — | 42.0 [32.8, 51.8] |" in table
    out = make_report([*runs, died], tmp_path / "out")
    md = out["markdown"].read_text()
    assert "4 evaluated runs of the 5 given" in md
    assert "stopped non-finite at 5,029 of 200,000 env steps (before its first checkpoint)" in md
    assert REASON in md.split("Diagnostics")[1]
    with open(out["csv"]) as f:
        assert {row["run_seed"] for row in csv.DictReader(f) if row["variant"] == "b0"} == {
            "1",
            "3",
        }
    with pytest.raises(UserError, match="none of the runs given has an evaluation"):
        make_report([died], tmp_path / "alone")  # nothing to plot: one line, not an empty plot
    # Without a run log it is not a run that started: the one-line hint to evaluate stays.
    (died / "run_log.jsonl").unlink()
    with pytest.raises(UserError, match="dclpp-dist evaluate"):
        load_runs([died])


def test_a_run_stopped_with_only_an_off_grid_final_checkpoint_says_to_evaluate_it(tmp_path, runs):
    # SIGTERM at 6,902 env steps writes a final checkpoint there, off the 10k grid: it can be
    # evaluated, and until it is the report says so instead of showing an empty run.
    stopped = tmp_path / "stopped"
    (stopped / "checkpoints").mkdir(parents=True)
    cfg = Config().to_dict()
    cfg["observation"]["variant"], cfg["run"]["seed"] = "b0", 2
    (stopped / "config.json").write_text(json.dumps(cfg))
    _log(stopped, {"event": "start", "env_steps": 0}, {"event": "stop", "env_steps": 6902})
    (stopped / "checkpoints" / "step_000006902.pt").write_bytes(b"")
    with pytest.raises(
        UserError, match="has checkpoints but no evaluation results; run `dclpp-dist evaluate"
    ):
        load_runs([*runs, stopped])
    write_eval_results(
        stopped / "checkpoints" / "step_000006902.pt",
        {"env_steps": 6902, "variant": "b0", "run_seed": 2},
        episodes(30),
    )
    run = [r for r in load_runs([*runs, stopped]) if r.run_dir == stopped][0]
    assert run.status == "stopped at 6,902 of 200,000 env steps"


def test_a_non_finite_stop_after_evaluated_checkpoints_is_flagged(tmp_path):
    stopped = _log(
        _with_config(write_run(tmp_path / "a", "b0", 1, [40, 45])),
        {"event": "start", "env_steps": 0},
        {"event": "failed", "env_steps": 25_100, "reason": REASON},
    )
    resumed = _log(
        _with_config(write_run(tmp_path / "b", "b0", 2, [40, 45])),
        {"event": "start", "env_steps": 0},
        {"event": "failed", "env_steps": 25_100, "reason": REASON},
        {"event": "start", "env_steps": 20_000},
        {"event": "stop", "env_steps": 30_000},
    )
    a, b = load_runs([stopped, resumed])
    assert not a.verdict.collapsed and a.verdict.stopped_non_finite_at_env_steps == 25_100
    assert "25,100" in a.verdict.diagnostics()[0]
    assert a.status == (
        "stopped non-finite at 25,100 of 200,000 env steps (newest evaluated checkpoint 20,000)"
    )
    assert not b.verdict.diagnostics()
    assert b.status == "stopped at 30,000 of 200,000 env steps, evaluated to 20,000"


def test_a_run_trained_to_its_target_but_not_fully_evaluated_is_not_called_stopped(tmp_path):
    run_dir = _log(
        _with_config(write_run(tmp_path / "a", "e3", 1, [40, 45])),
        {"event": "start", "env_steps": 0},
        {"event": "stop", "env_steps": 200_000},
    )
    (run,) = load_runs([run_dir])
    assert run.status == "trained to 200,000 of 200,000 env steps, evaluated to 20,000"


def test_each_arm_is_compared_with_e3_on_the_same_seed_over_shared_checkpoints(tmp_path, runs):
    # B0 seed 1: 30 / 50 / 64 against E3 seed 1: 20 / 30 / 42; a G2 seed 3 run with two of the
    # three checkpoints; a seed without an E3 run is not paired.
    g2 = write_run(tmp_path / "g2", "g2", 3, (10, 60), steps=(20_000, 40_000))
    lonely = write_run(tmp_path / "b0_9", "b0", 9, (50,), steps=(10_000,))
    table = paired_table(load_runs([*runs, g2, lonely]))
    lines = table.strip().splitlines()
    assert "Range (E3): mean success" in lines[0]
    assert "| Clearance (B0) | 1 | 10,000–30,000 (3) | 48.0 | 30.7 | +17.3 | 3 of 3 |" in lines
    assert "| Clearance (B0) | 3 | 10,000–30,000 (3) | 58.7 | 34.0 | +24.7 | 3 of 3 |" in lines
    assert "| Oracle motion (G2) | 3 | 20,000–20,000 (1) | 10.0 | 35.0 | -25.0 | 0 of 1 |" in lines
    assert not any("| 9 |" in line for line in lines) and len(lines) == 5
    assert paired_table(load_runs([lonely])) == ""


def test_arms_are_compared_task_by_task_with_mcnemar_and_a_bootstrap(tmp_path, runs):
    table = per_task_table(load_runs(runs))
    lines = table.strip().splitlines()
    # B0 seed 1 solves tasks 0-63, E3 seed 1 tasks 0-41 (episodes() solves the first n): 22
    # tasks only B0 solved, none only E3; exact McNemar p = 2 / 2^22.
    assert (
        "| Clearance (B0) | Range (E3) | 1 | 30,000 | 100 | 64.0 | 42.0 | 22 | 0 | "
        f"{2 / 2**22:.3g} |  |"
    ) in lines
    overall = [line for line in lines if "| all 2 |" in line]
    # Seeds 1 and 3: +22 and +34 points, mean +28; the interval brackets it and stays positive
    # (no resample of tasks can make B0 worse: no task is solved by E3 alone).
    assert len(overall) == 1 and "| +28.0 [+" in overall[0]
    low, high = (float(x) for x in overall[0].split("[")[1].rstrip(" |]").split(", "))
    assert 0 < low < 28.0 < high < 60
    assert per_task_table(load_runs(runs)) == table  # deterministic


def test_the_largest_evaluation_of_a_checkpoint_is_used_and_its_task_count_shown(tmp_path, runs):
    quick = runs[0] / "checkpoints" / "step_000030000.pt"
    write_eval_results(
        quick, {"env_steps": 30_000, "variant": "e3", "run_seed": 1}, episodes(7, n=10)
    )  # a 10-task look at the final checkpoint: 70 %
    assert (runs[0] / "checkpoints" / "step_000030000.eval.10tasks.json").is_file()
    rows = {r["variant"]: r for r in table_rows(load_runs(runs))}
    assert rows["e3"]["seeds"][1] == 42.0 and rows["e3"]["tasks"][1] == 100
    (runs[0] / "checkpoints" / "step_000030000.eval.json").unlink()
    (runs[0] / "checkpoints" / "step_000030000.eval.csv").unlink()
    table = markdown_table(table_rows(load_runs(runs)))
    assert "| Range (E3) | 70.0 [39.7, 89.2, 10 tasks] |" in table


def test_a_folder_of_runs_is_not_a_run_and_the_error_names_the_runs_inside(tmp_path):
    # `dclpp-dist report results/`: results/ holds runs (and other folders), it is not one.
    folder = tmp_path / "results"
    for name in ("e3_s1", "b0_s1"):
        (folder / name).mkdir(parents=True)
        (folder / name / "config.json").write_text(json.dumps(Config().to_dict()))
    (folder / "baselines").mkdir()  # no config.json, no run log: not named
    with pytest.raises(UserError, match="a folder of 2 run directories") as err:
        load_runs([folder])
    assert str(folder / "b0_s1") in str(err.value) and "baselines" not in str(err.value)
    # An empty folder is still told it is no run directory.
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="is it a run directory"):
        load_runs([tmp_path / "empty"])


def test_a_shipped_scenario_keeps_its_name_and_its_baselines(tmp_path, runs):
    from pathlib import Path

    from dclpp_dist.config import load_config
    from dclpp_dist.evaluation.runs import NAMED_SCENARIOS, scenario_key

    repo = Path(__file__).resolve().parents[3]
    for key, (_name, path) in NAMED_SCENARIOS.items():
        assert scenario_key(load_config([repo / path]).to_dict()["scenario"]) == key
    dense = load_config([repo / "configs/scenario_dense.yaml"]).to_dict()
    run = write_run(tmp_path / "dense_run", "e3", 1, (0, 10, 20))
    (run / "config.json").write_text(json.dumps(dense))
    pid = {"agent": "pid_expert", "n_tasks": 100, "metrics": summarize_episodes(episodes(42))}
    pid["scenario"] = dense["scenario"]
    (tmp_path / "pid_dense.json").write_text(json.dumps(pid))
    out = make_report([*runs, run], tmp_path / "out", [tmp_path / "pid_dense.json"])
    md = out["markdown"].read_text()
    assert (tmp_path / "out" / "success_curves_dense.png").is_file()
    dense_part = md.split("## On the dense scenario (configs/scenario_dense.yaml: ")[1]
    assert "PID expert (no obstacle avoidance) | 42.0 |" in dense_part
    assert "PID expert" not in md.split("## On the dense scenario")[0]
    assert "`success_curves_dense.png`" in dense_part


def test_the_distributed_and_the_serial_trainer_of_one_seed_are_set_side_by_side(tmp_path):
    serial = write_run(tmp_path / "serial", "e3", 1, (10, 40, 60))
    dist = write_run(tmp_path / "dist", "e3", 1, (12, 35, 58))
    b0 = write_run(tmp_path / "b0", "b0", 1, (20, 50, 64))
    for run, mode in ((serial, "serial"), (dist, "learner"), (b0, "learner")):
        (run / "run_log.jsonl").write_text(json.dumps({"event": "start", "mode": mode}) + "\n")
    runs = load_runs([serial, dist, b0])
    assert sorted(r.arm for r in runs) == ["b0", "e3", "e3+distributed"]
    assert {r.label for r in runs if r.arm == "e3+distributed"} == {
        "Range (E3), distributed trainer"
    }
    md = make_report([serial, dist, b0], tmp_path / "out")["markdown"].read_text()
    # The distributed E3 is compared with the serial E3 of its seed, task by task.
    row = next(
        line
        for line in md.splitlines()
        if line.startswith("| Range (E3), distributed trainer | Range (E3) | 1 |")
    )
    assert "| 58.0 | 60.0 |" in row
    # And at every checkpoint; with one serial seed there is no yardstick to judge by.
    section = md.split("### The distributed trainer against the serial one: Range (E3), seed 1")
    assert len(section) == 2
    assert "| 20,000 | 40.0 | 35.0 | -5.0 |" in section[1]
    assert "**Verdict: no yardstick yet" in section[1]
    serial2 = write_run(tmp_path / "serial2", "e3", 2, (20, 50, 70))
    (serial2 / "run_log.jsonl").write_text(json.dumps({"event": "start", "mode": "serial"}) + "\n")
    md = make_report([serial, dist, b0, serial2], tmp_path / "out2")["markdown"].read_text()
    # |58 - 60| etc. average 3 points; seeds 1 and 2 differ by 10 at each checkpoint.
    assert "mean |difference| 3.0 points" in md
    assert "mean |difference| 10.0 points" in md
    assert "**Verdict: agree within seed-to-seed noise.**" in md
    # Alone, a distributed run keeps its arm's plain name.
    assert [r.arm for r in load_runs([dist])] == ["e3"]
