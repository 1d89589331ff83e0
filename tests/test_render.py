"""crowdrl.render draws what the env holds: obstacles as polygons / walls, the lidar's rays
ending on what they hit (issue #30 item 8)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from matplotlib.figure import Figure
from matplotlib.patches import Polygon

from crowdrl.envs import CrowdNavEnv
from crowdrl.render import draw, frame_rgb, save_episode, snapshot
from crowdrl.sim.obstacles import point_distance


def _env(scenario: str, **kw) -> CrowdNavEnv:
    return CrowdNavEnv(1, scenario=scenario, num_humans=4, phase="test", **kw)


def test_snapshot_has_the_obstacles_and_the_lidar_scan():
    env = _env("circular_crossing_obstacles", lidar_rays=16, lidar_range=15.0)
    td = env.reset()
    snap = snapshot(env)
    s = env.state
    np.testing.assert_array_equal(snap["obstacles"], s["obstacles"][0].numpy())
    np.testing.assert_array_equal(snap["obstacle_vertices"], s["obstacle_vertices"][0].numpy())
    # the ranges in metres are the observation's normalised ones times the range
    np.testing.assert_allclose(snap["lidar"], td["lidar"][0].numpy() * env.cfg.lidar_range,
                               rtol=1e-6)
    # a ray that hits (lidar_humans is off: only obstacles) ends on an obstacle's boundary
    ends = snap["robot_pos"] + snap["lidar"][:, None] * np.stack(
        (np.cos(snap["lidar_angles"]), np.sin(snap["lidar_angles"])), -1)
    hit = snap["lidar"] < env.cfg.lidar_range - 1e-6
    assert hit.any()
    d = point_distance(torch.as_tensor(ends[hit]), s["obstacles"][0].double(),
                       s["obstacle_vertices"][0])
    assert float(d.max()) < 1e-4


def test_a_plain_env_snapshot_has_no_obstacles():
    snap = snapshot(_env("circle_crossing"))
    assert "obstacles" not in snap and "lidar" not in snap


@pytest.mark.parametrize("scenario", ["circular_crossing_obstacles", "doorway", "corridor"])
def test_draw_adds_a_patch_per_polygon_and_a_line_per_wall(scenario):
    env = _env(scenario, lidar_rays=8)
    env.reset()
    snap = snapshot(env)
    counts = snap["obstacle_vertices"]
    ax = Figure().subplots()
    draw(ax, snap, env.cfg, rays=False)
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    assert len(polys) == int((counts >= 3).sum())
    walls = [ln for ln in ax.lines if ln.get_linewidth() == 3]
    assert len(walls) == int((counts == 2).sum())
    assert (counts > 0).any()
    # with the rays: one line per ray more
    before = len(ax.lines)
    draw(ax, snap, env.cfg, rays=True)
    assert len(ax.lines) >= before + 8


def test_frame_and_gif_of_an_obstacle_scene(tmp_path):
    env = _env("doorway", lidar_rays=8)
    env.reset()
    img = frame_rgb(env)
    assert img.dtype == np.uint8 and img.shape == (400, 400, 3)
    # the grey of the obstacles is in the frame
    grey = (np.abs(img.astype(int) - 140) < 4).all(-1)
    assert grey.sum() > 50
    out = save_episode([snapshot(env)] * 2, env.cfg, tmp_path / "ep.gif", fps=2)
    assert out.exists() and out.stat().st_size > 0


def test_the_obstacle_layout_example_of_the_simulator_docs(tmp_path):
    """docs/simulator.md's "How to define an obstacle layout" runs: the scenario registers, its
    cases reset clear of the layout, the lidar sees the pillars and a frame draws them."""
    import re
    from pathlib import Path

    from crowdrl.sim import scenario as S

    text = (Path(__file__).resolve().parents[1] / "docs" / "simulator.md").read_text()
    part = text[text.index("**How to define an obstacle layout.**"):]
    code = re.search(r"```python\n(.*?)```", part, re.S).group(1)
    try:
        exec(compile(code, "simulator.md", "exec"), {})
        env = CrowdNavEnv(8, scenario="pillars", num_humans=6, phase="test", lidar_rays=32,
                          lidar_range=8.0)
        td = env.reset()
        s = env.state
        assert s["obstacle_vertices"][0].tolist() == [4, 4, 2]
        d = point_distance(s["human_pos"], s["obstacles"], s["obstacle_vertices"])
        assert bool((d > s["human_radius"]).all())
        # the robot at (-6, 0) faces +x: the forward ray passes between the mirrored boxes, the
        # rays at +-2 pi / 32 hit them at the same distance
        scan = td["lidar"]
        assert bool((scan[:, 0] == 1.0).all()) and bool((scan[:, 1] < 0.8).all())
        torch.testing.assert_close(scan[:, 1], scan[:, 31])
        img = frame_rgb(env)
        assert (np.abs(img.astype(int) - 140) < 4).all(-1).sum() > 50
    finally:
        S.SCENARIOS.pop("pillars", None)
