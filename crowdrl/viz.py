"""Drawing an env: a matplotlib frame of one env, a window for gymnasium's ``"human"`` mode, and
episodes recorded and saved as GIF / MP4 (the gymnasium adapter and `crowdrl.render` use it).
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import Any

import matplotlib

if (not os.environ.get("MPLBACKEND") and sys.platform.startswith("linux")
        and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))):
    matplotlib.use("Agg")  # headless: files only (a display keeps a window backend for "human")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from crowdrl.io import atomic_write  # noqa: E402
from crowdrl.sim.scenario import get_scenario  # noqa: E402


def snapshot(env: Any, i: int = 0) -> dict[str, np.ndarray]:
    """Copy what a frame needs of env ``i`` to numpy (rendering is off the hot path): the
    agents, the static obstacles (``obstacles`` ``[P, V, 2]`` / ``obstacle_vertices``) and the
    lidar scan (``lidar`` ranges in m, ``lidar_angles`` world-frame ray angles,
    ``lidar_range``) if the env has them."""
    from crowdrl.sim.lidar import ray_angles
    from crowdrl.sim.sensing import lidar, robot_heading, visibility

    s, cfg = env.state, env.cfg
    snap = {k: s[k][i].detach().cpu().numpy() for k in
            ("robot_pos", "robot_goal", "robot_theta", "human_pos", "human_radius", "human_goal")}
    snap["visible"] = visibility(s, cfg)[i].cpu().numpy()
    if "obstacles" in s:
        snap["obstacles"] = s["obstacles"][i].detach().cpu().numpy()
        snap["obstacle_vertices"] = s["obstacle_vertices"][i].cpu().numpy()
    if cfg.lidar_rays:
        snap["lidar"] = (lidar(s, cfg)[i] * cfg.lidar_range).detach().cpu().numpy()
        snap["lidar_range"] = float(cfg.lidar_range)
        heading = float(robot_heading(s, cfg)[i])
        snap["lidar_angles"] = heading + ray_angles(cfg.lidar_rays, dtype=torch.float64).numpy()
    if getattr(env, "K", 0):
        snap["pred_pos"] = s["pred_pos"][i].detach().cpu().numpy()
        snap["pred_mask"] = s["pred_mask"][i].cpu().numpy()
    snap["time"] = float(s["time"][i])
    return snap


def draw_obstacles(ax: plt.Axes, obstacles: np.ndarray, counts: np.ndarray,
                   color: str = "0.55") -> None:
    """Static obstacles: polygons filled grey, wall segments (2 vertices) as thick lines."""
    for verts, n in zip(obstacles, counts, strict=True):
        if n == 2:
            ax.plot(verts[:2, 0], verts[:2, 1], color=color, lw=3, solid_capstyle="butt",
                    zorder=2)
        elif n >= 3:
            ax.add_patch(Polygon(verts[:n], closed=True, color=color, zorder=2))


def draw_lidar(ax: plt.Axes, snap: dict[str, np.ndarray], color: str = "tab:green") -> None:
    """The lidar rays from the robot centre to their hits (a dot where a ray hit something)."""
    p, ranges, ang = snap["robot_pos"], snap["lidar"], snap["lidar_angles"]
    ends = p + ranges[:, None] * np.stack((np.cos(ang), np.sin(ang)), -1)
    for e in ends:
        ax.plot([p[0], e[0]], [p[1], e[1]], color=color, lw=0.5, alpha=0.6, zorder=1)
    hit = ranges < snap["lidar_range"] - 1e-6
    ax.plot(ends[hit, 0], ends[hit, 1], ".", color=color, ms=3, zorder=3)


def draw(ax: plt.Axes, snap: dict[str, np.ndarray], cfg: Any, title: str = "",
         rays: bool = True) -> None:
    """Robot (yellow), goal (red star), visible (blue) / undetected (red) humans, sensor circle,
    predicted positions (orange) when present, static obstacles (grey) and, with ``rays``, the
    lidar scan (green) when the snapshot has them."""
    ax.clear()
    lim = get_scenario(cfg.scenario).extent(cfg) + 1.0
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.add_patch(plt.Rectangle((-cfg.arena_size, -cfg.arena_size), 2 * cfg.arena_size,
                               2 * cfg.arena_size, fill=False, ls=":", color="grey"))
    rp = snap["robot_pos"]
    ax.add_patch(Circle(rp, cfg.robot_radius + cfg.sensor_range, fill=False, ls="--",
                        color="gold", lw=0.8))
    if "obstacles" in snap:
        draw_obstacles(ax, snap["obstacles"], snap["obstacle_vertices"])
    if rays and "lidar" in snap:
        draw_lidar(ax, snap)
    if "pred_pos" in snap:
        for j in np.nonzero(snap["pred_mask"])[0]:
            for k, p in enumerate(snap["pred_pos"][j]):
                ax.add_patch(Circle(p, snap["human_radius"][j], color="orange",
                                    alpha=0.35 * (1 - k / len(snap["pred_pos"][j])) + 0.05))
    for j, (p, r) in enumerate(zip(snap["human_pos"], snap["human_radius"], strict=True)):
        ax.add_patch(Circle(p, r, color="tab:blue" if snap["visible"][j] else "tab:red",
                            alpha=0.8))
        ax.text(p[0], p[1], str(j), fontsize=6, ha="center", va="center", color="white")
    ax.add_patch(Circle(rp, cfg.robot_radius, color="gold", ec="k"))
    th = float(snap["robot_theta"])
    ax.plot([rp[0], rp[0] + 0.5 * math.cos(th)], [rp[1], rp[1] + 0.5 * math.sin(th)], "k-", lw=1)
    ax.plot(*snap["robot_goal"], marker="*", color="red", ms=14)
    ax.set_title(title or f"t = {snap['time']:.2f} s", fontsize=9)


def frame_rgb(env: Any, i: int = 0) -> np.ndarray:
    """One frame of env ``i`` as an ``[H, W, 3]`` uint8 array (drawn off-screen with Agg
    whatever the pyplot backend, so no window opens)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 5), dpi=80)
    canvas = FigureCanvasAgg(fig)
    draw(fig.subplots(), snapshot(env, i), env.cfg)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


NON_INTERACTIVE = {"agg", "cairo", "pdf", "pgf", "ps", "svg", "template"}


class HumanViewer:
    """gymnasium's ``render_mode="human"``: a matplotlib window redrawn with env 0's frame at
    ``fps`` (with a non-interactive backend, e.g. headless, the figure is drawn, not shown)."""

    def __init__(self, fps: float = 4.0) -> None:
        self.interactive = matplotlib.get_backend().lower() not in NON_INTERACTIVE
        if self.interactive:
            plt.ion()
        self.fig, self.ax = plt.subplots(figsize=(5, 5), dpi=80)
        self.dt = 1.0 / fps

    def show(self, env: Any) -> None:
        draw(self.ax, snapshot(env, 0), env.cfg)
        if self.interactive:
            plt.pause(self.dt)
        else:
            self.fig.canvas.draw()

    def close(self) -> None:
        plt.close(self.fig)


def save_episode(snaps: list[dict[str, np.ndarray]], cfg: Any, out: str | Path,
                 fps: int = 8) -> Path:
    """Write frames to ``out`` (``.gif`` with Pillow, ``.mp4`` with ffmpeg when available)."""
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 5), dpi=80)
    anim = FuncAnimation(fig, lambda k: draw(ax, snaps[k], cfg), frames=len(snaps))
    writer = FFMpegWriter(fps=fps) if out.suffix == ".mp4" else PillowWriter(fps=fps)
    try:
        return atomic_write(out, lambda tmp: anim.save(tmp, writer=writer))
    finally:
        plt.close(fig)


def record_episode(env: Any, policy: Any = None, max_steps: int = 200,
                   case_id: int | None = None) -> tuple[list[dict[str, np.ndarray]], int]:
    """Run env 0 for one episode; returns the snapshots and the final outcome code."""
    from tensordict import TensorDict

    from crowdrl.sim.heuristics import goal_seeking_action

    reset_td = None
    if case_id is not None:
        reset_td = TensorDict({"case_id": torch.full((env.num_envs,), case_id)},
                              batch_size=env.batch_size, device=env.device)
    td = env.reset(reset_td)
    snaps = [snapshot(env)]
    outcome = 0
    for _ in range(max_steps):
        with torch.no_grad():
            if policy is None:
                td.set("action", goal_seeking_action(td))
            else:  # a LoadedPolicy: writes the action and ("next", "recurrent_state")
                td = policy.step(td)
        td = env.step(td)["next"]
        snaps.append(snapshot(env))
        if bool(td["done"][0, 0]):
            outcome = int(td["info", "outcome"][0])
            break
    return snaps, outcome
