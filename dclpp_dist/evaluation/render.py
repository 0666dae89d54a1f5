"""An animated GIF of one episode, drawn headless with matplotlib from the geometry NavEnv exposes.

IR-SIM's own renderer is off in NavEnv (plotting disabled at creation), so frames are drawn
here: the world square, obstacles (their current vertices), the goal and its arrival circle, the
robot rectangle, the path so far and the noisy LiDAR returns the agent saw. No irsim import.

    result = render_episode(env, policy_or_expert, task, "episode.gif")
    result["summary"]["arrived"], result["frames"]
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_FPS = 10


@dataclass(frozen=True)
class Frame:
    """The drawable state after a reset or a step, world frame [m]."""

    step: int
    robot: np.ndarray
    """(4, 2) robot rectangle corners."""
    obstacles: tuple[np.ndarray, ...]
    """(K_i, 2) boundary of each obstacle."""
    lidar_xy: np.ndarray
    """(M, 2) valid LiDAR returns."""
    position: tuple[float, float]
    """Robot centre."""


def capture_frame(env) -> Frame:
    """The current state of `env` (a NavEnv) as a `Frame`."""
    world = env.world
    x, y, yaw = world.robot_pose
    lidar_xy = np.zeros((0, 2))
    if env.last_ranges is not None:
        angles = np.asarray(world.lidar.angle_list, dtype=float) + yaw
        ranges, valid = np.asarray(env.last_ranges), np.asarray(env.last_valid, dtype=bool)
        r, a = ranges[valid], angles[valid]
        lidar_xy = np.column_stack((x + r * np.cos(a), y + r * np.sin(a)))
    return Frame(
        step=int(env.episode_summary()["steps"]),
        robot=np.asarray(world.robot.vertices, dtype=float).T.copy(),
        obstacles=tuple(np.asarray(o.vertices, dtype=float).T.copy() for o in world.obstacles),
        lidar_xy=lidar_xy,
        position=(x, y),
    )


def _outcome_text(summary: dict[str, Any]) -> str:
    from dclpp_dist.evaluation.metrics import outcome

    try:
        return outcome(summary)
    except ValueError:
        return "running"


def draw_frames(
    frames: list[Frame],
    layout,
    world_size_m: float,
    goal_threshold_m: float,
    step_time_s: float,
    out_path: str | Path,
    fps: int = DEFAULT_FPS,
    title: str = "",
    final_text: str = "",
) -> Path:
    """Write `frames` as a looping GIF (one matplotlib Agg figure, redrawn per frame)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle, Polygon
    from PIL import Image

    if not frames:
        raise ValueError("no frames to draw")
    fig = Figure(figsize=(5.0, 5.0), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.06, 0.88, 0.86))
    ax.set_xlim(0, world_size_m)
    ax.set_ylim(0, world_size_m)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.add_patch(
        Polygon(
            [[0, 0], [world_size_m, 0], [world_size_m, world_size_m], [0, world_size_m]],
            closed=True,
            fill=False,
            edgecolor="black",
        )
    )
    gx, gy = float(layout.goal[0]), float(layout.goal[1])
    ax.add_patch(Circle((gx, gy), goal_threshold_m, color="tab:green", alpha=0.35))
    ax.plot([gx], [gy], marker="*", color="tab:green", markersize=12)
    first = frames[0]
    obstacle_patches = [
        ax.add_patch(Polygon(v, closed=True, facecolor="0.55", edgecolor="0.3"))
        for v in first.obstacles
    ]
    robot_patch = ax.add_patch(
        Polygon(first.robot, closed=True, facecolor="tab:blue", edgecolor="navy")
    )
    (path_line,) = ax.plot([], [], color="tab:blue", linewidth=1.0)
    (lidar_dots,) = ax.plot([], [], linestyle="none", marker=".", markersize=1.5, color="tab:red")
    heading = ax.set_title(title, fontsize=9)

    images = []
    xs: list[float] = []
    ys: list[float] = []
    for i, frame in enumerate(frames):
        xs.append(frame.position[0])
        ys.append(frame.position[1])
        for patch, vertices in zip(obstacle_patches, frame.obstacles):
            patch.set_xy(vertices)
        robot_patch.set_xy(frame.robot)
        path_line.set_data(xs, ys)
        lidar_dots.set_data(frame.lidar_xy[:, 0], frame.lidar_xy[:, 1])
        text = f"{title}  t={frame.step * step_time_s:.1f} s"
        if i == len(frames) - 1 and final_text:
            text += f"  {final_text}"
        heading.set_text(text)
        canvas.draw()
        rgba = np.asarray(canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy()))
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    duration_ms = max(20, int(round(1000 / max(fps, 1))))
    # The last frame lingers for a second so that the outcome can be read.
    durations = [duration_ms] * (len(images) - 1) + [max(duration_ms, 1000)]
    images[0].save(
        out, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0
    )
    return out


def render_episode(
    env,
    policy_or_expert,
    task,
    out_path: str | Path,
    fps: int = DEFAULT_FPS,
    every: int = 1,
    label: str = "",
) -> dict[str, Any]:
    """Play `task` with the agent, recording a frame every `every` steps (and the last one), and
    write the GIF; returns {"summary", "frames", "path"}."""
    from dclpp_dist.evaluation.evaluate import run_episode

    frames: list[Frame] = []
    last: list[Frame] = []

    def on_step(e) -> None:
        frame = capture_frame(e)
        last[:] = [frame]
        if frame.step % max(every, 1) == 0:
            frames.append(frame)

    summary = run_episode(env, policy_or_expert, task, on_step=on_step)
    if last and (not frames or frames[-1].step != last[0].step):
        frames.append(last[0])
    s = env.scenario_config
    layout = env.layout
    title = (
        f"{label + '  ' if label else ''}task {summary['task_seed']}  "
        f"L={summary['speed_limit_mps']:g} m/s"
    )
    final = _outcome_text(summary)
    if final == "success":
        final += f" ({summary['time_s']:.1f} s, {summary['path_length_m']:.1f} m)"
    path = draw_frames(
        frames,
        layout,
        s.world_size_m,
        s.goal_threshold_m,
        s.step_time_s,
        out_path,
        fps=fps,
        title=title,
        final_text=final,
    )
    return {"summary": summary, "frames": len(frames), "path": path}


def gif_frame_count(path: str | Path) -> int:
    """Frames in a GIF file."""
    from PIL import Image

    with Image.open(path) as im:
        return int(getattr(im, "n_frames", 1))


__all__ = ["Frame", "capture_frame", "draw_frames", "gif_frame_count", "render_episode"]
