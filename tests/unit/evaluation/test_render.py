"""Rendering: GIF frames from synthetic geometry, and the expert CLI path end to end."""

import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from dclpp_dist.cli import main
from dclpp_dist.evaluation.render import Frame, draw_frames, gif_frame_count


def _square(cx, cy, r):
    return np.array([[cx - r, cy - r], [cx + r, cy - r], [cx + r, cy + r], [cx - r, cy + r]])


def test_draw_frames_writes_an_animated_gif(tmp_path):
    frames = [
        Frame(
            step=i,
            robot=_square(2 + 0.5 * i, 2, 0.3),
            obstacles=(_square(5, 5 + 0.2 * i, 0.5),),
            lidar_xy=np.array([[4.5, 5.0 + 0.2 * i]]),
            position=(2 + 0.5 * i, 2.0),
        )
        for i in range(3)
    ]
    layout = SimpleNamespace(goal=np.array([8.0, 8.0]))
    out = draw_frames(
        frames,
        layout,
        world_size_m=10.0,
        goal_threshold_m=0.2,
        step_time_s=0.1,
        out_path=tmp_path / "sub" / "x.gif",
        title="t",
        final_text="success",
    )
    assert out.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert gif_frame_count(out) == 3


def test_render_needs_exactly_one_of_path_and_expert(tmp_path, capsys):
    assert main(["render", "--task", "4000001"]) == 2
    assert main(["render", str(tmp_path), "--expert", "--task", "4000001"]) == 2
    assert main(["render", str(tmp_path), "--task", "4000001"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 3


@pytest.mark.slow
def test_render_expert_episode_to_gif(tmp_path):
    out = tmp_path / "episode.gif"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dclpp_dist",
            "render",
            "--expert",
            "--task",
            "4000001",
            "--out",
            str(out),
            "--max-steps",
            "12",
            "--set",
            "scenario.n_obstacles=3",
            "--set",
            "scenario.n_obstacles_consider_robot=1",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    assert 1 < gif_frame_count(out) <= 13
    assert "task 4000001:" in proc.stdout


@pytest.mark.parametrize(("floor", "arm"), [(0.01, "b0"), (1e-8, "b0+paper-exact")])
def test_render_titles_a_checkpoint_by_its_arm_not_its_bare_variant(
    tmp_path, monkeypatch, floor, arm
):
    from dclpp_dist.evaluation import render
    from tests.unit.evaluation.test_evaluate import _fake_episodes, tiny_config, write_checkpoint

    cfg = tiny_config("b0", [f"model.reciprocal_floor_m={floor}"])
    path = write_checkpoint(tmp_path, cfg=cfg)
    seen = {}

    def fake_render(env, agent, task, out, **kw):
        seen["label"] = kw["label"]
        summary = _fake_episodes(1)[0]
        return {"summary": {**summary, "task_seed": task}, "frames": 1, "path": out}

    monkeypatch.setattr(render, "render_episode", fake_render)
    main(["render", str(path), "--task", "4000001", "--out", str(tmp_path / "e.gif")])
    assert seen["label"] == f"{arm} {path.name}"
