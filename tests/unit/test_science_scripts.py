"""launch/science/: the evaluation loop plays only the protocol's 10k checkpoints, and stop.sh
stops a named run with SIGTERM (so that it writes its final checkpoint) and waits for it;
reevaluate.sh plays copies of committed checkpoints; the stability table, the scenario
statistics and compare_evals read what they are given; keep_pending keeps the policies of
unevaluated checkpoints until their evaluations are committed."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _fake_science_dir(tmp_path):
    science = tmp_path / "science"
    (science / "venv" / "bin").mkdir(parents=True)
    (science / "logs").mkdir()
    (science / "CODE_SHA").write_text("abc\n")
    (science / "code-abc").mkdir()
    (science / "code-abc" / ".commit").write_text("abc0123456789\n")
    python = science / "venv" / "bin" / "python"
    # Records what it was asked to evaluate instead of evaluating it.
    python.write_text(
        '#!/usr/bin/env bash\necho "$@" >> "$CALLS"\necho "$DCLPP_GIT_COMMIT" >> "$CALLS.commit"\n'
    )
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
    # Each evaluation records the snapshot's commit, not "unknown".
    assert set((tmp_path / "calls.commit").read_text().split()) == {"abc0123456789"}


def test_eval_loop_stops_when_the_science_dir_is_missing(tmp_path):
    env = {**os.environ, "SCIENCE_DIR": str(tmp_path / "gone"), "ITERATIONS": "1"}
    done = subprocess.run(
        ["bash", str(ROOT / "launch/science/eval_loop.sh")],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 1
    assert not (tmp_path / "runs").exists() and not (tmp_path / "logs").exists()


def test_reevaluate_plays_a_copy_of_each_committed_checkpoint_in_the_science_dir(tmp_path):
    science = _fake_science_dir(tmp_path)
    committed = tmp_path / "results" / "e3_s1" / "checkpoints" / "step_000200000.pt"
    committed.parent.mkdir(parents=True)
    committed.write_bytes(b"weights")
    (committed.parent.parent / "config.json").write_text("{}")
    calls = tmp_path / "calls"
    env = {**os.environ, "SCIENCE_DIR": str(science), "CALLS": str(calls)}
    script = str(ROOT / "launch/science/reevaluate.sh")
    # Named relative to the caller's directory, as a user types it from the work tree.
    done = subprocess.run(
        ["bash", script, "results/e3_s1/checkpoints/step_000200000.pt"],
        env=env,
        cwd=tmp_path,
        timeout=30,
    )
    assert done.returncode == 0
    copy = science / "reeval" / "e3_s1" / "checkpoints" / "step_000200000.pt"
    assert copy.read_bytes() == b"weights"
    assert (science / "reeval" / "e3_s1" / "config.json").read_text() == "{}"
    assert calls.read_text().split()[:4] == ["-m", "dclpp_dist", "evaluate", str(copy)]
    assert (tmp_path / "calls.commit").read_text().split() == ["abc0123456789"]
    assert sorted(p.name for p in committed.parent.iterdir()) == ["step_000200000.pt"]
    missing = subprocess.run(
        ["bash", script, str(tmp_path / "nope.pt")], env=env, capture_output=True, text=True
    )
    assert missing.returncode == 2 and "no such checkpoint" in missing.stderr


def test_baselines_play_the_four_controllers_with_config_paths_read_from_the_snapshot(tmp_path):
    science = _fake_science_dir(tmp_path)
    (science / "dense").mkdir()
    (science / "dense" / "pid.json").write_text('{"done": 1}')  # already played: skipped
    calls = tmp_path / "calls"
    env = {**os.environ, "SCIENCE_DIR": str(science), "CALLS": str(calls), "CORES": "0"}
    done = subprocess.run(
        [
            "bash",
            str(ROOT / "launch/science/baselines.sh"),
            "dense",
            "--config",
            "configs/scenario_dense.yaml",
        ],
        env=env,
        cwd=tmp_path,
        timeout=30,
    )
    assert done.returncode == 0
    lines = calls.read_text().splitlines()
    assert [line.split()[4] for line in lines] == ["avoider", "random", "still"]
    config = str(science / "code-abc" / "configs" / "scenario_dense.yaml")
    assert all(f"--config {config} --out dense/" in line for line in lines)
    assert set((tmp_path / "calls.commit").read_text().split()) == {"abc0123456789"}


@pytest.mark.parametrize(
    "command",
    [
        "dclpp_dist train --serial --resume runs/{name}",  # run.sh
        "dclpp_dist train --auto-resume --run-dir runs/{name} --run-id {name}",  # run_dist.sh
    ],
)
def test_stop_sh_sends_sigterm_to_the_named_run_only_and_waits(tmp_path, command):
    name = f"fake_run_{os.getpid()}"
    marker = tmp_path / "got_term"
    # A stand-in for the run's train process that records SIGTERM.
    script = f"trap 'touch {marker}; exit 0' TERM; while true; do sleep 0.1; done"
    target = subprocess.Popen(["bash", "-c", script, command.format(name=name)])
    other = subprocess.Popen(["bash", "-c", script, command.format(name=name + "x")])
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


def _stability_run(root, name, reached, health, failed=None):
    import json

    run = root / name
    (run / "checkpoints").mkdir(parents=True)
    cfg = {
        "observation": {"variant": "b0"},
        "run": {"seed": 3, "env_steps": 20_000},
        "model": {"reciprocal_floor_m": 0.01},
    }
    (run / "config.json").write_text(json.dumps(cfg))
    events = [{"event": "start", "env_steps": 0}, {"event": "checkpoint", "env_steps": reached}]
    if failed:
        events.append({"event": "failed", "env_steps": reached, "reason": failed})
    (run / "run_log.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    for step, doc in health.items():
        (run / "checkpoints" / f"step_{step:09d}.health.json").write_text(json.dumps(doc))
        (run / "checkpoints" / f"step_{step:09d}.pt").write_bytes(b"")
    return run


def test_stability_table_fails_a_stop_a_non_finite_health_file_and_a_short_run(tmp_path):
    import json
    import sys

    fine = {"critic_alpha": -0.03, "critic_optim_nonfinite": 0.0, "critic_exp_avg_sq_max": 2.0}
    runs = [
        _stability_run(tmp_path, "good", 20_000, {10_000: fine, 20_000: fine}),
        _stability_run(tmp_path, "stopped", 20_000, {10_000: fine}, failed="non-finite critic"),
        # json.dumps writes Infinity, as the learner's health files do
        _stability_run(
            tmp_path, "inf", 20_000, {20_000: {**fine, "critic_exp_avg_sq_max": float("inf")}}
        ),
        _stability_run(
            tmp_path, "counted", 20_000, {20_000: {**fine, "critic_optim_nonfinite": 1}}
        ),
        _stability_run(tmp_path, "short", 10_000, {10_000: fine}),
    ]
    out = tmp_path / "table.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "launch/science/stability_table.py"), "--json", str(out)]
        + [str(r) for r in runs],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1, proc.stderr
    rows = {r["run"]: r for r in json.loads(out.read_text())["runs"]}
    assert [n for n, r in rows.items() if r["passed"]] == ["good"]
    assert rows["stopped"]["stops"] == ["non-finite critic"]
    assert rows["inf"]["health_not_finite"] == ["20000: critic_exp_avg_sq_max"]
    assert rows["counted"]["health_not_finite"] == ["20000: critic_optim_nonfinite"]
    assert rows["short"]["env_steps_reached"] == 10_000
    assert "1 of 5 runs passed." in proc.stdout
    only_good = subprocess.run(
        [sys.executable, str(ROOT / "launch/science/stability_table.py"), str(runs[0])],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert only_good.returncode == 0 and "| yes |" in only_good.stdout


def test_scenario_stats_reads_the_validation_layouts_of_the_given_scenario():
    def stats(*overrides):
        sets = [a for o in overrides for a in ("--set", o)]
        out = subprocess.run(
            [sys.executable, str(ROOT / "launch/science/scenario_stats.py"), *sets],
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        )
        return json.loads(out.stdout)

    base = stats("scenario.n_obstacles=4", "scenario.n_obstacles_consider_robot=2")
    far = stats(
        "scenario.n_obstacles=4",
        "scenario.n_obstacles_consider_robot=2",
        "scenario.min_start_goal_distance_m=8",
    )
    assert base["density"]["n_tasks"] == 100 and base["density"]["n_obstacles"] == 4
    assert base["trip_length"]["share_under_5m"] > 0
    assert far["trip_length"]["q25_m"] >= 8.0 and far["trip_length"]["share_under_5m"] == 0


def test_compare_evals_counts_changed_outcomes_task_by_task(tmp_path):
    from dclpp_dist.evaluation.eval_results import write_eval_results

    def episode(seed, result, steps):
        return {
            "task_seed": seed,
            "speed_limit_mps": 1.0,
            "steps": steps,
            "time_s": steps / 10,
            "path_length_m": 5.0,
            "arrived": result == "success",
            "collided": result == "collision",
            "left_world": False,
            "truncated": result == "timeout",
        }

    plays = {
        "orig": ["success", "collision", "success", "timeout"],
        "new": ["success", "success", "collision", "timeout"],
    }
    paths = []
    for name, outcomes in plays.items():
        ckpt = tmp_path / name / "e3_s1" / "checkpoints" / "step_000200000.pt"
        ckpt.parent.mkdir(parents=True)
        steps = [100, 120, 130, 400] if name == "orig" else [100, 150, 130, 400]
        meta = {"env_steps": 200_000, "variant": "e3", "run_seed": 1}
        if name == "new":
            meta |= {"code_commit": "0d84e64fb7", "host": "vm", "cpu_model": "AMD EPYC"}
        eps = [episode(4_000_001 + i, o, s) for i, (o, s) in enumerate(zip(outcomes, steps))]
        paths.append(write_eval_results(ckpt, meta, eps)[0])
    script = str(ROOT / "launch/science/compare_evals.py")
    out = subprocess.run(
        [sys.executable, script, *map(str, paths)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    row = out.stdout.splitlines()[-1]
    assert row.startswith("| e3_s1 | 50 % (not recorded) | 50 % (0d84e64 on vm (AMD EPYC)) |")
    assert "2: collision→success 1, success→collision 1" in row
    assert "1 / 1 (p = 1.00)" in row and "| 3 of 4 |" in row
    odd = subprocess.run(
        [sys.executable, script, str(paths[0])], capture_output=True, text=True, timeout=60
    )
    assert odd.returncode == 2 and "in pairs" in odd.stderr


def test_queue_skips_finished_runs_and_stops_at_one_that_returns_unfinished(tmp_path):
    science = _fake_science_dir(tmp_path)
    # The fake `python -m dclpp_dist train` writes the run's config; runs named in $FINISH
    # also reach their target (a checkpoint at env step 100), the others stop short.
    (science / "venv" / "bin" / "python").write_text(
        "#!/usr/bin/env bash\n"
        'echo "$@" >> "$CALLS"\n'
        'prev=""; for a in "$@"; do case $prev in --run-dir|--resume) dir=$a;; esac; prev=$a; done\n'
        'mkdir -p "$dir/checkpoints"\n'
        'echo \'{"run": {"env_steps": 100}}\' > "$dir/config.json"\n'
        'touch "$dir/checkpoints/step_000000050.pt"\n'
        'if [[ " $FINISH " == *" $(basename "$dir") "* ]]; then\n'
        '  touch "$dir/checkpoints/step_000000100.pt"; fi\n'
    )
    done_before = science / "runs" / "a" / "checkpoints"
    done_before.mkdir(parents=True)
    (done_before.parent / "config.json").write_text('{"run": {"env_steps": 100}}')
    (done_before / "step_000000100.pt").write_bytes(b"")
    queue = tmp_path / "queue.txt"
    queue.write_text(
        "# comment\n\na --variant e3\nb --variant b0 --set run.seed=2\nc --variant e3\nd --x\n"
    )
    calls = tmp_path / "calls"
    env = {**os.environ, "SCIENCE_DIR": str(science), "CALLS": str(calls), "FINISH": "b"}
    script = str(ROOT / "launch/science/queue.sh")
    out = subprocess.run(
        ["bash", script, "0", str(queue)], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1
    started = [line.split() for line in calls.read_text().splitlines()]
    assert [s[s.index("--run-id") + 1] for s in started] == ["b", "c"]
    assert started[0][-4:] == ["--variant", "b0", "--set", "run.seed=2"]
    assert "a: finished, skipped" in out.stdout and "c: returned unfinished" in out.stdout
    assert not (science / "runs" / "d").exists()
    # Run again: b is skipped now, and c (which has a checkpoint) is resumed, not restarted.
    calls.unlink()
    again = subprocess.run(
        ["bash", script, "0", str(queue)],
        env={**env, "FINISH": "c d"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert again.returncode == 0, again.stdout + again.stderr
    lines = calls.read_text().splitlines()
    assert "--resume runs/c" in lines[0] and "--run-id d" in lines[1] and len(lines) == 2
    assert "every run finished" in again.stdout
    missing = subprocess.run(["bash", script, "0", str(tmp_path / "nope")], env=env, timeout=30)
    assert missing.returncode == 2


def test_queue_on_a_new_machine_skips_committed_finished_runs_and_never_restarts_a_lost_one(
    tmp_path,
):
    science = _fake_science_dir(tmp_path)
    # The fake train resumes or starts a run and leaves it unfinished.
    (science / "venv" / "bin" / "python").write_text('#!/usr/bin/env bash\necho "$@" >> "$CALLS"\n')
    results = tmp_path / "results"
    for name, status in (("a", "finished"), ("b", "stopped at 11291 of 200000 env steps")):
        (results / name).mkdir(parents=True)
        (results / name / "run_info.json").write_text(json.dumps({"status": status}))
    (results / "c").mkdir()
    (results / "c" / "run_info.json").write_text('{"status": "stopped at 50 of 100 env steps"}')
    kept = science / "runs" / "c" / "checkpoints"  # c's directory survived: it resumes
    kept.mkdir(parents=True)
    (kept / "step_000000050.pt").write_bytes(b"")
    queue = tmp_path / "queue.txt"
    queue.write_text("a --variant e3\nb --variant e3\nd --variant e3\n")
    calls = tmp_path / "calls"
    env = {**os.environ, "SCIENCE_DIR": str(science), "CALLS": str(calls)}
    (science / "RESULTS_DIR").write_text(f"{results}\n")  # as snapshot.sh records it
    script = str(ROOT / "launch/science/queue.sh")
    out = subprocess.run(
        ["bash", script, "0", str(queue)], env=env, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 1
    assert f"a: finished (committed in {results}/a), skipped" in out.stdout
    assert "b: " in out.stdout and "not started again under the same name" in out.stdout
    assert (
        "(stopped at 11291 of 200000 env steps)" in out.stdout and "(for example br)" in out.stdout
    )
    assert not calls.exists() and not (science / "runs" / "b").exists()  # nor d, after it
    queue.write_text("c --variant e3\n")
    resumed = subprocess.run(
        ["bash", script, "0", str(queue)], env=env, capture_output=True, text=True, timeout=60
    )
    assert resumed.returncode == 1 and "--resume runs/c" in calls.read_text()
    # Without a record of the results (an older snapshot) the queue starts runs as before.
    (science / "RESULTS_DIR").unlink()
    queue.write_text("b --variant e3\n")
    calls.unlink()
    fresh = subprocess.run(
        ["bash", script, "0", str(queue)], env=env, capture_output=True, text=True, timeout=60
    )
    assert fresh.returncode == 1 and "--run-id b" in calls.read_text()


def test_the_shipped_queues_are_train_command_lines_with_distinct_names(monkeypatch):
    from dclpp_dist.cli import make_parser
    from dclpp_dist.commands.runflags import config_from_run_flags

    monkeypatch.chdir(ROOT)  # config paths in the queues are relative to the repo, as in run.sh
    names = []
    for queue in sorted((ROOT / "launch/science/queues").glob("*.txt")):
        for line in queue.read_text().splitlines():
            if not line.strip() or line.startswith("#"):
                continue
            name, *flags = line.split()
            names.append(name)
            args = make_parser().parse_args(["train", "--serial", "--run-id", name, *flags])
            cfg = config_from_run_flags(args).checked()
            assert cfg.run.env_steps == 200_000 and f"run.seed={cfg.run.seed}" in line
    assert len(names) == len(set(names)) >= 8


def test_run_dist_starts_a_resumable_distributed_run_at_the_snapshot(tmp_path):
    science = _fake_science_dir(tmp_path)
    calls = tmp_path / "calls"
    env = {**os.environ, "SCIENCE_DIR": str(science), "CALLS": str(calls), "PORT": "7999"}
    flags = ["--variant", "e3", "--config", "configs/scenario_dense.yaml", "--set", "run.seed=1"]
    done = subprocess.run(
        ["bash", str(ROOT / "launch/science/run_dist.sh"), "dist_e3", "0", *flags],
        env=env,
        timeout=30,
    )
    assert done.returncode == 0
    args = calls.read_text().split()
    assert args[:4] == ["-m", "dclpp_dist", "train", "--auto-resume"]
    joined = " ".join(args)
    assert "--run-dir runs/dist_e3 --run-id dist_e3 --actors 1 --threads 1" in joined
    assert "--listen tcp/127.0.0.1:7999" in joined
    assert f"--config {science}/code-abc/configs/scenario_dense.yaml" in joined
    assert (tmp_path / "calls.commit").read_text().split() == ["abc0123456789"]


def test_snapshot_copies_the_committed_scripts_without_rewriting_a_running_one(tmp_path):
    science = _fake_science_dir(tmp_path)
    running = science / "eval_loop.sh"
    running.write_text("old\n")
    old_inode = running.stat().st_ino
    with open(running) as held:  # as a running bash holds it
        done = subprocess.run(
            ["bash", str(ROOT / "launch/science/snapshot.sh")],
            env={**os.environ, "SCIENCE_DIR": str(science)},
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert done.returncode == 0, done.stderr
        assert held.read() == "old\n"  # the open file was not rewritten
    head = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    short = head[:7]
    assert (science / "CODE_SHA").read_text().strip() == short
    assert running.stat().st_ino != old_inode
    committed = subprocess.run(
        ["git", "-C", str(ROOT), "show", "HEAD:launch/science/eval_loop.sh"],
        capture_output=True,
        text=True,
    ).stdout
    assert running.read_text() == committed
    assert (science / "queue.sh").is_file() and (science / "run.sh").is_file()
    assert (science / "RESULTS_DIR").read_text().strip() == str(ROOT / "results")
    assert sorted(p.name for p in (science / "queues").iterdir()) == [
        "issue24_core0.txt",
        "issue24_core1.txt",
    ]


def test_keep_pending_keeps_unevaluated_policies_until_their_evaluation_is_committed(tmp_path):
    import torch

    from dclpp_dist.config import load_config
    from dclpp_dist.evaluation.evaluate import load_for_evaluation
    from dclpp_dist.learning.checkpoint import save_checkpoint
    from dclpp_dist.learning.learner import Learner

    tiny = [
        "model.encoder_channels=[8]",
        "model.hidden_width=16",
        "model.n_hidden_layers=1",
        "observation.variant=e3",
    ]
    cfg = load_config([], tiny).checked()
    learner = Learner(cfg.model, cfg.sac, "e3")
    run, out = tmp_path / "runs" / "e3_s1", tmp_path / "results" / "e3_s1"
    for n in (10_000, 20_000, 30_000, 34_561, 40_000):
        w = learner.policy_weights()
        payload = {
            "policy": {k: torch.from_numpy(a) for k, a in w.arrays.items()},
            "policy_version": w.version,
            "motion_lambda": w.motion_lambda,
            "variant": "e3",
            "config": cfg.to_dict(),
            "episodes": 3,
            "learner": learner.state_dict(),
        }
        save_checkpoint(run, n, payload)
    (run / "checkpoints" / "step_000010000.eval.json").write_text("{}")  # evaluated, not collected
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "step_000020000.eval.json").write_text("{}")  # evaluated and collected
    script = str(ROOT / "launch/science/keep_pending.py")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}

    def keep(*args):
        return subprocess.run(
            [sys.executable, script, *map(str, args)],
            capture_output=True,
            text=True,
            timeout=120,
            env=env,
        )

    first = keep(run, out)
    assert first.returncode == 0, first.stderr
    assert "kept [30000, 40000]" in first.stdout and "pending now [30000, 40000]" in first.stdout
    pending = out / "pending" / "checkpoints"
    assert sorted(p.name for p in pending.iterdir()) == [
        "step_000030000.pt",
        "step_000040000.pt",
    ]
    copy = torch.load(pending / "step_000030000.pt", weights_only=True)
    assert copy["learner"] == {"policy_only": True, "updates": learner.updates}
    assert torch.equal(
        copy["policy"][next(iter(w.arrays))], payload["policy"][next(iter(w.arrays))]
    )
    load_for_evaluation(pending / "step_000030000.pt")  # what `evaluate` plays loads
    assert "kept none" in keep(run, out).stdout  # a second call copies nothing again

    # The machine is lost; the 30k copy is played elsewhere, beside itself.
    import shutil

    shutil.rmtree(tmp_path / "runs")
    for suffix in ("json", "csv"):
        (pending / f"step_000030000.eval.{suffix}").write_text("{}")
    later = keep(run, out)
    assert later.returncode == 0, later.stderr
    assert "adopted [30000]" in later.stdout and "removed [30000]" in later.stdout
    assert (out / "checkpoints" / "step_000030000.eval.csv").is_file()
    assert [p.name for p in pending.iterdir()] == ["step_000040000.pt"]
    (out / "checkpoints" / "step_000040000.eval.json").write_text("{}")
    assert "removed [40000]" in keep(run, out).stdout
    assert not (out / "pending").exists()  # nothing left to keep

    bad = keep(tmp_path / "nowhere", tmp_path / "results" / "b0_s1")
    assert (
        bad.returncode == 2 and bad.stderr.startswith("error: ") and "Traceback" not in bad.stderr
    )
    zero = keep(run, out, "--every", "0")
    assert zero.returncode == 2 and "--every must be positive" in zero.stderr
