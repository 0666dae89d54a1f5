"""Evaluation: determinism across worker counts, rate breakdowns, skipping, rejection, watcher."""

import json
import subprocess
import sys
import threading
import time

import pytest
import torch

from dclpp_dist.cli import main
from dclpp_dist.config import load_config
from dclpp_dist.errors import UserError
from dclpp_dist.evaluation.eval_results import (
    eval_json_path,
    list_eval_results,
    write_eval_results,
)
from dclpp_dist.evaluation.evaluate import (
    evaluate_checkpoint,
    is_evaluated,
    load_for_evaluation,
    pending_checkpoints,
    select_tasks,
)
from dclpp_dist.learning.checkpoint import save_checkpoint

TINY = [
    "scenario.n_obstacles=3",
    "scenario.n_obstacles_consider_robot=1",
    "scenario.max_steps=50",
    "model.encoder_channels=[8,8]",
    "model.hidden_width=16",
    "model.n_hidden_layers=1",
    "model.n_mixture_components=2",
    "run.seed=7",
]


def tiny_config(variant="b0", extra=()):
    return load_config([], [*TINY, f"observation.variant={variant}", *extra]).checked()


def write_checkpoint(run_dir, env_steps=100, variant="b0", cfg=None, **changes):
    """A checkpoint as the learner node writes it, from an untrained tiny learner."""
    from dclpp_dist.learning.learner import Learner

    cfg = cfg or tiny_config(variant)
    learner = Learner(cfg.model, cfg.sac, cfg.observation.variant)
    w = learner.policy_weights()
    payload = {
        "policy": {k: torch.from_numpy(a) for k, a in w.arrays.items()},
        "policy_version": w.version,
        "motion_lambda": w.motion_lambda,
        "variant": cfg.observation.variant,
        "config": cfg.to_dict(),
        "episodes": 0,
        "counters": {"env_steps": env_steps},
        "learner": learner.state_dict(),
    }
    payload.update(changes)
    return save_checkpoint(run_dir, env_steps, payload)


def cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------- fast unit tests


def test_select_tasks_is_a_prefix_of_the_validation_split():
    tasks = select_tasks(4)
    assert [t.seed for t in tasks] == [4_000_001, 4_000_002, 4_000_003, 4_000_004]
    with pytest.raises(UserError):
        select_tasks(101)


def test_load_for_evaluation_reads_meta_from_the_stored_config(tmp_path):
    path = write_checkpoint(tmp_path, env_steps=300)
    loaded = load_for_evaluation(path)
    assert loaded.config.scenario.max_steps == 50
    assert loaded.meta["env_steps"] == 300 and loaded.meta["run_seed"] == 7
    assert loaded.meta["variant"] == "b0" and loaded.meta["deterministic"] is True


@pytest.mark.parametrize(
    "case", ["corrupt", "variant_field", "policy_shape", "no_policy", "run_dir_variant"]
)
def test_evaluate_rejects_corrupt_or_mismatched_checkpoints(tmp_path, capsys, case):
    run_dir = tmp_path / "run"
    if case == "corrupt":
        path = write_checkpoint(run_dir)
        path.write_bytes(b"not a checkpoint at all")
    elif case == "variant_field":
        path = write_checkpoint(run_dir, variant="b0")
        data = torch.load(path, weights_only=True)
        data["variant"] = "g2"
        torch.save(data, path)
    elif case == "policy_shape":
        other = tiny_config("b0", ["model.hidden_width=32"])
        from dclpp_dist.learning.learner import Learner

        arrays = Learner(other.model, other.sac, "b0").policy_weights().arrays
        path = write_checkpoint(run_dir, policy={k: torch.from_numpy(a) for k, a in arrays.items()})
    elif case == "no_policy":
        path = write_checkpoint(run_dir)
        data = torch.load(path, weights_only=True)
        del data["policy"]
        torch.save(data, path)
    else:
        path = write_checkpoint(run_dir, variant="b0")
        (run_dir / "config.json").write_text(json.dumps(tiny_config("e3").to_dict()))
    code, out, err = cli(capsys, "evaluate", str(path), "--tasks", "2", "--workers", "1")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and err.startswith("dclpp-dist: error: ")
    assert not eval_json_path(path, 2).exists()


def test_usage_mistakes_exit_2_with_one_line(tmp_path, capsys):
    for argv in (
        ["evaluate"],
        ["evaluate", str(tmp_path), "--expert"],
        ["evaluate", str(tmp_path / "missing.pt")],
        ["evaluate", "--expert", "--tasks", "101"],
        ["evaluate", str(tmp_path), "--set", "scenario.max_steps=3"],
        ["evaluate", str(tmp_path)],
    ):
        code, _out, err = cli(capsys, *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1, argv


def _fake_episodes(n):
    return [
        {
            "task_seed": 4_000_001 + i,
            "speed_limit_mps": 1.0,
            "steps": 10,
            "time_s": 1.0,
            "path_length_m": 2.0,
            "arrived": True,
            "collided": False,
            "left_world": False,
            "truncated": False,
        }
        for i in range(n)
    ]


def test_run_dir_skips_checkpoints_evaluated_on_the_same_task_count(tmp_path, capsys):
    a = write_checkpoint(tmp_path, env_steps=100)
    b = write_checkpoint(tmp_path, env_steps=200)
    meta = {"env_steps": 100, "variant": "b0", "run_seed": 7}
    write_eval_results(a, meta, _fake_episodes(4))
    assert is_evaluated(a, 4) and not is_evaluated(a, 5) and not is_evaluated(b, 4)
    assert pending_checkpoints(tmp_path, 4) == [b]
    assert pending_checkpoints(tmp_path, 5) == [a, b]
    assert pending_checkpoints(tmp_path, 4, force=True) == [a, b]
    eval_json_path(b, 4).write_text("{corrupt")
    assert pending_checkpoints(tmp_path / "checkpoints", 4) == [b]
    write_eval_results(b, {**meta, "env_steps": 200}, _fake_episodes(4))
    code, out, _err = cli(capsys, "evaluate", str(tmp_path), "--tasks", "4", "--json")
    assert code == 0
    doc = json.loads(out.strip().splitlines()[-1])
    assert doc["results"] == [] and doc["skipped"] == [str(a), str(b)]


def test_an_existing_evaluation_is_never_replaced_without_force(tmp_path, capsys):
    path = write_checkpoint(tmp_path, env_steps=100)
    meta = {"env_steps": 100, "variant": "b0", "run_seed": 7}
    write_eval_results(path, meta, _fake_episodes(4))
    before = eval_json_path(path, 4).read_text()
    with pytest.raises(UserError, match="already"):
        write_eval_results(path, meta, _fake_episodes(4)[:3] + _fake_episodes(1))
    code, out, err = cli(capsys, "evaluate", str(path), "--tasks", "4", "--workers", "1")
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1
    assert "--force" in err
    assert eval_json_path(path, 4).read_text() == before
    # A quick look on fewer tasks goes to its own file and leaves the protocol's name free.
    assert eval_json_path(path, 4).name == "step_000000100.eval.4tasks.json"
    assert not eval_json_path(path).exists()


# ------------------------------------------------------------------------- real episodes (slow)


@pytest.mark.slow
def test_same_checkpoint_gives_identical_results_with_1_or_2_workers(tmp_path):
    path = write_checkpoint(tmp_path / "run", env_steps=100)
    seen = []
    one = evaluate_checkpoint(
        path, tasks=4, workers=1, write=False, progress=lambda *a: seen.append(a)
    )
    two = evaluate_checkpoint(path, tasks=4, workers=2)
    assert one["episodes"] == two["episodes"]
    assert [e["task_seed"] for e in two["episodes"]] == [4_000_001 + i for i in range(4)]
    assert all(e["steps"] <= 50 for e in two["episodes"])
    assert [s[1] for s in seen] == [1, 2, 3, 4] and all(s[2] == 4 for s in seen)
    stored = json.loads(eval_json_path(path, 4).read_text())
    assert stored["episodes"] == two["episodes"] and stored["n_tasks"] == 4
    assert stored["env_steps"] == 100 and stored["run_seed"] == 7


@pytest.mark.slow
def test_expert_per_speed_limit_breakdown_adds_up(tmp_path):
    sets = [a for s in TINY[:3] for a in ("--set", s)]
    out_file = tmp_path / "expert.json"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "evaluate",
            "--expert",
            "--tasks",
            "40",
            "--workers",
            "2",
            "--json",
            "--out",
            str(out_file),
            *sets,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "[evaluate pid_expert] 40/40 tasks" in proc.stderr
    m = json.loads(proc.stdout.strip().splitlines()[-1])["results"][0]["metrics"]
    assert m["n_tasks"] == 40 and sum(m["counts"].values()) == 40
    assert set(m["by_speed_limit"]) == {"1.0", "2.0"}
    assert [b["n_tasks"] for b in m["by_speed_limit"].values()] == [33, 7]
    for name, count in m["counts"].items():
        assert sum(b["counts"][name] for b in m["by_speed_limit"].values()) == count
    assert m["counts"]["success"] > 0
    assert len(json.loads(out_file.read_text())["episodes"]) == 40


@pytest.mark.slow
def test_watcher_evaluates_a_checkpoint_written_after_it_started_and_stops(tmp_path):
    from dclpp_dist.evaluation.eval_watcher import watch_and_evaluate

    stop = threading.Event()
    result = {}
    thread = threading.Thread(
        target=lambda: result.setdefault(
            "done", watch_and_evaluate(tmp_path, tasks=2, workers=1, stop=stop.is_set, poll_s=0.2)
        )
    )
    thread.start()
    try:
        time.sleep(0.5)
        path = write_checkpoint(tmp_path, env_steps=100)
        deadline = time.monotonic() + 60
        while not eval_json_path(path, 2).exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert eval_json_path(path, 2).exists()
    finally:
        stop.set()
        thread.join(30)
    assert not thread.is_alive()
    assert result["done"] == [path]


def test_eval_every_spacing_picks_one_checkpoint_per_interval(tmp_path):
    from dclpp_dist.evaluation.eval_watcher import spaced

    names = [tmp_path / f"step_{n:09d}.pt" for n in (5000, 10000, 15000, 20000, 30000)]
    chosen = spaced(names, 10000, -1)
    assert [int(p.stem[5:]) for p in chosen] == [5000, 10000, 20000, 30000]
    assert [int(p.stem[5:]) for p in spaced(names, 10000, 10000)] == [20000, 30000]


def test_random_baseline_is_seeded_per_task_and_still_baseline_never_moves():
    import numpy as np

    from dclpp_dist.evaluation.evaluate import RandomAgent, StillAgent, run_episode, select_tasks
    from dclpp_dist.sim.env import NavEnv

    cfg = tiny_config()
    a, b = RandomAgent(), RandomAgent()
    a.reset(4_000_001)
    first = [a.act(None, None) for _ in range(3)]
    b.reset(4_000_002)
    b.reset(4_000_001)  # the same task gives the same actions, whatever was played before
    assert np.array_equal(np.stack(first), np.stack([b.act(None, None) for _ in range(3)]))
    assert all(np.all(np.abs(x) <= 1.0) for x in first)
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    summary = run_episode(env, StillAgent(), select_tasks(1)[0])
    assert summary["path_length_m"] == pytest.approx(0.0, abs=1e-9)
    assert not summary["arrived"]


class RecordingPolicy:
    """A fake `Policy` that drives forward, turning slightly, and keeps every observation."""

    def __init__(self):
        self.points, self.states = [], []

    def load_weights(self, weights):
        pass

    def act(self, points, state, deterministic):
        import numpy as np

        self.points.append(points.copy())
        self.states.append(state.copy())
        return np.array([0.5, 0.2], np.float32)


def test_empty_scan_agent_shows_only_empty_bins_and_the_real_state():
    import numpy as np

    from dclpp_dist.evaluation.evaluate import EmptyScanAgent, PolicyAgent, run_episode
    from dclpp_dist.sim.env import NavEnv

    for variant in ("b0", "e3"):
        cfg = tiny_config(variant)
        env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
        empty = env.empty_points()
        real, blind = RecordingPolicy(), RecordingPolicy()
        task = select_tasks(3)[2]
        a = run_episode(env, real, task)
        b = run_episode(env, EmptyScanAgent(PolicyAgent(blind), empty), task)
        assert a == b  # the same actions, so the same episode: only the scan differs
        assert len(blind.points) == a["steps"] > 0
        assert all(np.array_equal(p, empty) for p in blind.points)
        assert np.array_equal(np.stack(blind.states), np.stack(real.states))
        assert any(not np.array_equal(p, empty) for p in real.points)  # obstacles were in range
    # An empty world's observation is the empty scan itself.
    cfg = tiny_config("b0", ["scenario.n_obstacles=0", "scenario.n_obstacles_consider_robot=0"])
    env = NavEnv(cfg.scenario, cfg.observation, run_seed=cfg.run.seed)
    assert np.array_equal(env.reset_task(select_tasks(1)[0])["points"].numpy(), env.empty_points())
    with pytest.raises(ValueError, match="empty scan"):
        EmptyScanAgent(PolicyAgent(RecordingPolicy()), empty).act(empty[:10], np.zeros(8))


def test_empty_scan_flag_mistakes_are_one_line_and_nothing_is_written(tmp_path, capsys):
    path = write_checkpoint(tmp_path, env_steps=100)
    for argv in (
        ["evaluate", "--expert", "--empty-scan"],
        ["evaluate", "--baseline", "random", "--empty-scan"],
        ["evaluate", str(tmp_path), "--empty-scan"],
        ["evaluate", str(tmp_path / "missing.pt"), "--empty-scan"],
    ):
        code, _out, err = cli(capsys, *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1, argv
        assert err.startswith("dclpp-dist: error: ")
    with pytest.raises(UserError, match="write=False"):
        evaluate_checkpoint(path, tasks=1, workers=1, empty_scan=True)
    assert list_eval_results(tmp_path) == []


@pytest.mark.slow
def test_empty_scan_evaluation_of_a_checkpoint_prints_and_writes_nothing(tmp_path, capsys):
    path = write_checkpoint(tmp_path, env_steps=100)
    code, out, _err = cli(
        capsys, "evaluate", str(path), "--empty-scan", "--tasks", "2", "--workers", "1", "--json"
    )
    assert code == 0 and list_eval_results(tmp_path) == []
    result = json.loads(out.strip().splitlines()[-1])["results"][0]
    assert result["empty_scan"] is True and result["n_tasks"] == 2
    assert result["eval_json"] is None
    code, out, _err = cli(
        capsys, "evaluate", str(path), "--empty-scan", "--tasks", "1", "--workers", "1"
    )
    assert code == 0 and "(empty scan)" in out and list_eval_results(tmp_path) == []


def test_baseline_flag_mistakes_are_one_line(capsys):
    for argv in (
        ["evaluate", "--baseline", "random", "--expert"],
        ["evaluate", "--baseline", "random", "--out", "/no/such/dir/x.json", "--tasks", "1"],
    ):
        code, _out, err = cli(capsys, *argv)
        assert code == 2 and len(err.strip().splitlines()) == 1, argv


@pytest.mark.slow
def test_avoider_baseline_runs_end_to_end_and_is_filed_as_privileged_avoider(tmp_path, capsys):
    from pathlib import Path

    smoke = Path(__file__).resolve().parents[3] / "configs" / "smoke.yaml"
    out_file = tmp_path / "avoider.json"
    code, out, err = cli(
        capsys,
        "evaluate",
        "--baseline",
        "avoider",
        "--config",
        str(smoke),
        "--tasks",
        "2",
        "--workers",
        "2",
        "--json",
        "--out",
        str(out_file),
    )
    assert code == 0, err[-2000:]
    assert "[evaluate privileged_avoider] 2/2 tasks" in err
    result = json.loads(out.strip().splitlines()[-1])["results"][0]
    assert result["agent"] == "privileged_avoider" and result["n_tasks"] == 2
    doc = json.loads(out_file.read_text())
    assert doc["agent"] == "privileged_avoider" and doc["baseline"] == "avoider"
    assert doc["scenario"]["max_steps"] == 200 and doc["scenario"]["n_obstacles"] == 20
    assert [e["task_seed"] for e in doc["episodes"]] == [4_000_001, 4_000_002]
    assert all(e["steps"] <= 200 and e["path_length_m"] > 0.5 for e in doc["episodes"])


def test_the_avoider_baseline_needs_the_env_it_plays():
    from dclpp_dist.evaluation.evaluate import AvoiderAgent, make_baseline_agent

    with pytest.raises(ValueError):
        make_baseline_agent("avoider", tiny_config())
    assert isinstance(make_baseline_agent("avoider", tiny_config(), env=object()), AvoiderAgent)


def test_avoider_agent_reads_the_true_state_and_beats_pid_on_a_blocked_line():
    import math

    import numpy as np

    from dclpp_dist.config import ObservationConfig, ScenarioConfig
    from dclpp_dist.evaluation.evaluate import AvoiderAgent, ExpertAgent
    from dclpp_dist.sim.env import NavEnv, ObstacleLayout, TaskLayout
    from dclpp_dist.sim.expert import PIDExpert

    scenario = ScenarioConfig(n_obstacles=1, n_obstacles_consider_robot=0, max_steps=300)
    env = NavEnv(scenario, ObservationConfig(), run_seed=0)
    t = np.arange(64) * (2 * math.pi / 64)
    wall = ObstacleLayout(
        vertices=np.column_stack((0.8 * np.cos(t), 0.8 * np.sin(t))),
        position=np.array([10.0, 10.0]),
        goal=np.array([10.0, 10.0]),
        speed_mps=0.0,
        is_circle=True,
        radius_m=0.8,
    )
    blocked = TaskLayout(
        seed=5_000_001,
        speed_limit_mps=1.0,
        accel_v_mps2=2.0,
        accel_omega_radps2=3.0,
        start=np.array([5.0, 10.0, 0.0]),
        goal=np.array([15.0, 10.0]),
        obstacles=(wall,),
    )

    def play(agent):
        td = env.reset_layout(blocked)
        agent.reset(0)
        for _ in range(scenario.max_steps):
            td.set("action", torch.as_tensor(agent.act(None, td["state"].numpy())))
            nxt = env.step(td)["next"]
            if bool(nxt["done"]):
                break
            td = nxt.select("points", "state").clone(recurse=False)
        return env.episode_summary()

    avoider = AvoiderAgent(env)
    env.reset_layout(blocked)
    robot, obstacles = avoider.views()
    assert robot.pose == pytest.approx((5.0, 10.0, 0.0)) and robot.goal == (15.0, 10.0)
    assert (robot.accel_v_mps2, robot.accel_omega_radps2) == (2.0, 3.0)
    assert obstacles.centres == pytest.approx(np.array([[10.0, 10.0]]))
    assert obstacles.radii == pytest.approx([0.8])
    assert play(ExpertAgent(PIDExpert(dt_s=0.1)))["collided"]
    summary = play(avoider)
    assert summary["arrived"] and not summary["collided"]
