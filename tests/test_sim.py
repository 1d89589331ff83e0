"""Simulator physics, geometry and scenario (pure functions)."""

import math

import pytest
import torch

from crowdrl.sim import core
from crowdrl.sim.config import SimConfig
from crowdrl.sim.geometry import (
    clip_norm,
    preferred_velocity,
    surface_distance,
    unicycle_command,
    unicycle_move,
    visible,
)
from crowdrl.sim.outcome import Outcome
from crowdrl.sim.rng import BatchRNG, derive_key
from crowdrl.sim.scenario import resample_humans, sample_robot, spawn_humans
from crowdrl.sim.social_force import social_force_velocities


def test_social_force_closed_form_two_agents():
    """v' = v + dt (KI (v_des - v) + A exp((ri + rj - d) / B) e_ji), then clip to v_pref."""
    pos = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]], dtype=torch.float64)
    vel = torch.tensor([[[0.2, 0.0], [0.0, 0.0]]], dtype=torch.float64)
    goal = torch.tensor([[[0.0, 5.0], [1.0, -5.0]]], dtype=torch.float64)
    radius = torch.tensor([[0.3, 0.4]], dtype=torch.float64)
    vp = torch.tensor([[1.0, 0.5]], dtype=torch.float64)
    out = social_force_velocities(pos, vel, goal, radius, vp, A=2.0, B=1.0, KI=1.0, dt=0.25)
    rep = 2.0 * math.exp((0.7 - 1.0) / 1.0)
    v0 = torch.tensor([0.2, 0.0]) + 0.25 * (torch.tensor([0.0, 1.0]) - torch.tensor([0.2, 0.0])
                                            + rep * torch.tensor([-1.0, 0.0]))
    v1 = 0.25 * (torch.tensor([0.0, -0.5]) + rep * torch.tensor([1.0, 0.0]))
    v0 = v0 * min(1.0, 1.0 / float(v0.norm()))
    v1 = v1 * min(1.0, 0.5 / float(v1.norm()))
    assert torch.allclose(out[0, 0], v0.double(), atol=1e-12)
    assert torch.allclose(out[0, 1], v1.double(), atol=1e-12)


def test_social_force_clips_to_v_pref_and_masks():
    pos = torch.tensor([[[0.0, 0.0], [0.5, 0.0], [9.0, 9.0]]])
    vel = torch.tensor([[[3.0, 0.0], [0.0, 0.0], [1.0, 1.0]]])
    goal = torch.tensor([[[10.0, 0.0], [0.5, 5.0], [0.0, 0.0]]])
    r = torch.full((1, 3), 0.3)
    vp = torch.tensor([[1.0, 0.7, 1.0]])
    mask = torch.tensor([[True, True, False]])
    out = social_force_velocities(pos, vel, goal, r, vp, mask=mask)
    assert torch.all(out[0, :2].norm(dim=-1) <= vp[0, :2] + 1e-6)
    assert torch.equal(out[0, 2], torch.zeros(2))
    out2 = social_force_velocities(pos[:, :2], vel[:, :2], goal[:, :2], r[:, :2], vp[:, :2])
    assert torch.allclose(out[0, :2], out2[0])


def test_clip_norm_only_rescales_long_vectors():
    v = torch.tensor([[3.0, 4.0], [0.3, 0.4], [0.0, 0.0]])
    out = clip_norm(v, 1.0)
    assert torch.allclose(out[0], torch.tensor([0.6, 0.8]))
    assert torch.equal(out[1], v[1])
    assert torch.equal(out[2], v[2])


def test_preferred_velocity_unit_beyond_one_metre():
    pos = torch.zeros(2, 2)
    goal = torch.tensor([[3.0, 4.0], [0.3, 0.4]])
    pv = preferred_velocity(pos, goal)
    assert torch.allclose(pv[0], torch.tensor([0.6, 0.8]))
    assert torch.allclose(pv[1], goal[1])


def test_unicycle_command_limits_and_accumulation():
    a = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [0.05, 0.01]])
    v, dth = unicycle_command(a, torch.tensor([0.95, -0.95, 0.2]), v_pref=1.0,
                              dv_range=(-0.1, 0.087), dtheta_max=0.06)
    assert torch.allclose(v, torch.tensor([1.0, -1.0, 0.25]))
    assert torch.allclose(dth, torch.tensor([0.06, -0.06, 0.01]))


def test_unicycle_arc_is_exact():
    """Constant v and dtheta per step trace a circle of radius v dt / dtheta."""
    pos, th = torch.zeros(1, 2, dtype=torch.float64), torch.zeros(1, dtype=torch.float64)
    v = torch.tensor([1.0], dtype=torch.float64)
    dth, dt = torch.tensor([0.05], dtype=torch.float64), 0.25
    radius = 1.0 * dt / 0.05
    for _ in range(40):
        pos, th = unicycle_move(pos, th, v, dth, dt)
        assert abs(float((pos - torch.tensor([0.0, radius])).norm()) - radius) < 1e-9
    straight, _ = unicycle_move(torch.zeros(1, 2), torch.zeros(1), torch.ones(1),
                                torch.zeros(1), dt)
    assert torch.allclose(straight, torch.tensor([[0.25, 0.0]]))


def test_visibility_range_boundary_is_surface_to_surface():
    robot = torch.zeros(1, 2, dtype=torch.float64)
    r_h = torch.tensor([[0.4, 0.4, 0.4]], dtype=torch.float64)
    # centre distances: exactly at range (5 + 0.3 + 0.4), just inside, just outside
    d = torch.tensor([5.7, 5.7 - 1e-6, 5.7 + 1e-6], dtype=torch.float64)
    humans = torch.stack((d, torch.zeros(3, dtype=torch.float64)), -1)[None]
    vis = visible(robot, torch.zeros(1, dtype=torch.float64), 0.3, humans, r_h,
                  sensor_range=5.0, fov=2 * math.pi)
    assert vis.tolist() == [[True, True, False]]
    # a 180-degree FOV facing +x hides a human behind the robot
    behind = torch.tensor([[[-1.0, 0.0], [1.0, 0.0]]], dtype=torch.float64)
    vis = visible(robot, torch.zeros(1, dtype=torch.float64), 0.3, behind, r_h[:, :2],
                  sensor_range=5.0, fov=math.pi)
    assert vis.tolist() == [[False, True]]


def _state(b=3, n=2):
    z = torch.zeros
    return {
        "robot_pos": z(b, 2), "robot_vel": z(b, 2), "robot_goal": torch.full((b, 2), 5.0),
        "robot_theta": z(b), "robot_v": z(b),
        "human_pos": torch.full((b, n, 2), 3.0), "human_vel": z(b, n, 2),
        "human_goal": z(b, n, 2), "human_radius": torch.full((b, n), 0.3),
        "human_v_pref": torch.ones(b, n), "neighbor_dist": torch.full((b,), 10.0),
        "time": z(b), "step_count": torch.zeros(b, dtype=torch.int64),
    }


def test_termination_precedence_timeout_collision_goal():
    cfg = SimConfig(num_humans=2)
    s = _state(4)
    # env 0: nothing; env 1: goal; env 2: goal + collision; env 3: goal + collision + timeout
    s["robot_pos"][1:] = 5.0
    s["human_pos"][2:, 0] = torch.tensor([5.2, 5.0])
    s["time"][3] = 49.0
    out, d_min, gdist = core.assess(s, cfg)
    assert out.tolist() == [Outcome.NOTHING, Outcome.GOAL, Outcome.COLLISION, Outcome.TIMEOUT]
    assert torch.allclose(d_min[2], torch.tensor(0.2 - 0.6))
    # reference timeout fires at t >= time_limit - 1 = 49 s; "exact" at 50 s
    s["time"][:] = torch.tensor([48.75, 49.0, 49.75, 50.0])
    s["robot_pos"][:] = 0.0
    s["human_pos"][:] = 3.0
    ref, _, _ = core.assess(s, cfg)
    exact, _, _ = core.assess(s, cfg.replace(timeout="exact"))
    assert (ref == Outcome.TIMEOUT).tolist() == [False, True, True, True]
    assert (exact == Outcome.TIMEOUT).tolist() == [False, False, False, True]


def test_goal_radius_holonomic_and_unicycle():
    assert SimConfig().effective_goal_radius == 0.3
    assert SimConfig(kinematics="unicycle").effective_goal_radius == 0.6


def _rng(b, seed=0):
    rng = BatchRNG(b)
    rng.seed(torch.arange(b), derive_key(seed, torch.arange(b)))
    return rng


def test_robot_start_goal_distance_and_arena():
    cfg = SimConfig()
    rng = _rng(256)
    pos, goal, theta = sample_robot(rng, torch.arange(256), cfg, torch.float32)
    assert torch.all((pos - goal).norm(dim=-1) >= 8.0)
    assert torch.all(pos.abs() <= 6.0) and torch.all(goal.abs() <= 6.0)
    assert torch.allclose(theta, torch.full_like(theta, math.pi / 2))


@pytest.mark.parametrize("scenario", ["circle_crossing", "square_crossing"])
def test_spawn_clearance(scenario):
    cfg = SimConfig(scenario=scenario)
    b = 64
    rng = _rng(b, 3)
    idx = torch.arange(b)
    rp, rg, _ = sample_robot(rng, idx, cfg, torch.float64)
    h = spawn_humans(rng, idx, cfg, rp, rg, torch.float64)
    r = h["human_radius"]
    assert torch.all((r >= 0.3) & (r <= 0.5))
    assert torch.all((h["human_v_pref"] >= 0.5) & (h["human_v_pref"] <= 1.5))
    # every human's start keeps r_i + r_j + 0.25 from earlier humans' starts and goals, and
    # from the robot's start and goal
    p, g = h["human_pos"], h["human_goal"]
    # circle (CN++): start vs every position and goal; square (CrowdNav): start vs positions,
    # goal vs goals
    pairs = [(p, p), (p, g)] if scenario == "circle_crossing" else [(p, p), (g, g)]
    for i in range(cfg.num_humans):
        for j in range(i):
            min_d = r[:, i] + r[:, j] + cfg.effective_spawn_clearance
            for mine, theirs in pairs:
                assert torch.all((mine[:, i] - theirs[:, j]).norm(dim=-1) >= min_d - 1e-9)
        assert torch.all((p[:, i] - rp).norm(dim=-1) >= r[:, i] + 0.3 + 0.25 - 1e-9)
    if scenario == "circle_crossing":
        assert torch.allclose(g, -p)
        # reference noise is U(0, 2) per axis: start = circle point + positive noise
        R = cfg.circle_radius
        circ = p - torch.clamp(p - p / p.norm(dim=-1, keepdim=True) * R, 0, 2)
        assert torch.all((p.norm(dim=-1) > R - 1e-6) | (circ.norm(dim=-1) > 0))
    else:
        assert torch.all(torch.sign(p[..., 0]) == -torch.sign(g[..., 0]))


@pytest.mark.parametrize("native", ["auto", "torch"])
def test_square_crossing_goal_height_is_independent_of_the_side(native):
    """The reference draws side, start x, start y, goal x and goal y independently: a start in
    the right half says nothing about whether the goal is above or below the centre."""
    cfg = SimConfig(scenario="square_crossing")
    b = 200
    rng = _rng(b, 5)
    rng.backend = native
    idx = torch.arange(b)
    rp, rg, _ = sample_robot(rng, idx, cfg, torch.float64)
    h = spawn_humans(rng, idx, cfg, rp, rg, torch.float64)
    right = h["human_pos"][..., 0] > 0
    above = h["human_goal"][..., 1] > 0
    # 4000 humans: each of the four (side, height) cells near a quarter (was 1/2, 0, 0, 1/2)
    for side in (True, False):
        for up in (True, False):
            frac = ((right == side) & (above == up)).double().mean().item()
            assert 0.2 < frac < 0.3, (side, up, frac)


def test_placement_in_env_chunks_and_uniform_at_match_the_whole_batch(monkeypatch):
    """Large batches are placed in chunks of envs; the humans must not depend on the chunking,
    and ``uniform_at`` must return exactly the matching elements of ``uniform``."""
    import crowdrl.sim.scenario as scenario

    cfg = SimConfig()
    b = 40
    rng = _rng(b, 7)
    idx = torch.arange(b)
    rp, rg, _ = sample_robot(rng, idx, cfg, torch.float32)
    whole = spawn_humans(rng, idx, cfg, rp, rg, torch.float32)
    monkeypatch.setattr(scenario, "PLACE_CHUNK_ENVS", 7)
    chunked = spawn_humans(rng, idx, cfg, rp, rg, torch.float32)
    for k in whole:
        assert torch.equal(whole[k], chunked[k]), k
    full = rng.uniform(idx, (20, 8, 4), 123)
    sel = torch.tensor([[5, 70], [0, 639], [3, 3]])
    part = rng.uniform_at(idx[[2, 9, 39]], sel, 123)
    assert torch.equal(part, full.flatten(1)[[2, 9, 39]].gather(1, sel))


def test_goal_change_and_respawn_touch_only_selected_humans():
    cfg = SimConfig(num_humans=4)
    b = 8
    rng = _rng(b, 5)
    idx = torch.arange(b)
    rp, rg, _ = sample_robot(rng, idx, cfg, torch.float64)
    h = spawn_humans(rng, idx, cfg, rp, rg, torch.float64)
    state = {"robot_pos": rp, "robot_goal": rg, **h}
    state["human_vel"] = torch.ones_like(state["human_vel"])
    before = {k: v.clone() for k, v in state.items()}
    which = torch.zeros(b, 4, dtype=torch.bool)
    which[2, 1] = True
    which[5, 3] = True
    resample_humans(rng, state, which, cfg, mode="goal")
    changed = (state["human_goal"] != before["human_goal"]).any(-1)
    assert torch.equal(changed, which)
    assert torch.equal(state["human_pos"], before["human_pos"])
    # a new goal lies on the circle (centred noise of at most v_pref / 2 per axis)
    g = state["human_goal"][which]
    assert torch.all((g.norm(dim=-1) - cfg.circle_radius).abs() <= 1.5 / 2 * math.sqrt(2) + 1e-6)
    before = {k: v.clone() for k, v in state.items()}
    resample_humans(rng, state, which, cfg, mode="respawn")
    moved = (state["human_pos"] != before["human_pos"]).any(-1)
    assert torch.equal(moved, which)
    assert torch.all(state["human_vel"][which] == 0)
    assert torch.all(state["human_vel"][~which] == 1)
    assert torch.allclose(state["human_goal"][which], -state["human_pos"][which])


def test_human_future_is_side_effect_free_and_matches_stepping():
    cfg = SimConfig(num_humans=5, human_model="sf")
    s = _state(2, 5)
    s["human_pos"] = torch.randn(2, 5, 2) * 3
    s["human_goal"] = torch.randn(2, 5, 2) * 3
    snapshot = {k: v.clone() for k, v in s.items()}
    fut = core.human_future(s, cfg, 5)
    assert fut.shape == (2, 5, 5, 2)
    for k in s:
        assert torch.equal(s[k], snapshot[k])
    pos, vel = s["human_pos"], s["human_vel"]
    st = dict(s)
    for k in range(5):
        v = core.human_velocities(st, cfg)
        st = dict(st, human_vel=v, human_pos=st["human_pos"] + v * cfg.dt)
        assert torch.allclose(fut[:, :, k], st["human_pos"])
    del pos, vel


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="num_humans"):
        SimConfig(num_humans=0).validate()
    with pytest.raises(ValueError, match="sensor_range"):
        SimConfig(sensor_range=-1).validate()
    with pytest.raises(ValueError, match="human_radius_range"):
        SimConfig(human_radius_range=(-0.1, 0.5)).validate()
    with pytest.raises(ValueError, match="scenario"):
        SimConfig(scenario="maze").validate()
    with pytest.raises(ValueError, match="human_model"):
        SimConfig(human_model="rvo").validate()
    with pytest.raises(ValueError, match="unknown simulator option"):
        SimConfig().replace(humnas=3)


def test_nan_state_is_reported():
    s = _state(3)
    s["human_pos"][1, 0, 0] = float("nan")
    with pytest.raises(FloatingPointError, match=r"human_pos \(envs \[1\]\)"):
        core.check_finite(s)


def test_surface_distance():
    d = surface_distance(torch.zeros(1, 2), 0.3, torch.tensor([[[1.0, 0.0]]]),
                         torch.tensor([[0.4]]))
    assert torch.allclose(d, torch.tensor([[0.3]]))


def test_the_env_state_is_docs_design_md_s_table():
    """Every key of an environment's state is in crowdrl.sim.core.EnvState and has the shape
    docs/design.md's state table gives it (B envs, N humans, M history, K predicted steps)."""
    import re
    from pathlib import Path

    from crowdrl.envs import CrowdNavEnv
    from crowdrl.sim.core import STATE_KEYS, EnvState, SimState

    text = (Path(__file__).resolve().parents[1] / "docs" / "design.md").read_text()
    table = text.split("## Simulator state")[1].split("\n## ")[0]
    want = {}
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) < 2 or not cells[0].startswith("`"):
            continue
        keys = re.findall(r"`(\w+)`", cells[0])
        shapes = re.findall(r"`\[([^\]]*)\]`", cells[1])
        for k, shape in zip(keys, shapes * len(keys) if len(shapes) == 1 else shapes,
                            strict=True):
            want[k] = shape
    assert set(want) == set(EnvState.__annotations__)
    assert STATE_KEYS == tuple(SimState.__annotations__)
    env = CrowdNavEnv(3, predictor="const_vel", num_humans=4)
    env.reset()
    dims = {"B": 3, "N": 4, "M": env.M, "K": env.K}
    for k, v in env.state.items():
        assert k in want, k
        shape = tuple(dims[d] if d in dims else int(d) for d in want[k].replace(" ", "").split(","))
        assert tuple(v.shape) == shape, (k, tuple(v.shape), want[k])
    assert set(STATE_KEYS) <= set(env.state)
