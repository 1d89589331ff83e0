"""The social-force robot baseline against CrowdNav's ``socialforce`` policy as CrowdNav++
configures it for the robot (trained_models/SF_no_rand: sf.A 2, sf.B 1, sf.KI 1, dt 0.25,
v_pref 1, radius 0.3, holonomic, robot.visible False): the formula transcribed step by step,
and the humans not seeing the robot (issue #32, item 15; docs/evaluation.md)."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict

from crowdrl.baselines import SocialForceRobotPolicy
from crowdrl.sim.config import SimConfig
from crowdrl.sim.humans import get_human_model


def reference_sf(robot: dict, humans: list[dict], A: float = 2.0, B: float = 1.0,
                 KI: float = 1.0, dt: float = 0.25) -> tuple[float, float]:
    """CrowdNav's SOCIAL_FORCE.predict, step by step in plain Python."""
    dx, dy = robot["gx"] - robot["px"], robot["gy"] - robot["py"]
    dist = np.sqrt(dx**2 + dy**2)
    des_vx, des_vy = dx / dist * robot["v_pref"], dy / dist * robot["v_pref"]
    pull_x, pull_y = KI * (des_vx - robot["vx"]), KI * (des_vy - robot["vy"])
    push_x = push_y = 0.0
    for h in humans:
        ex, ey = robot["px"] - h["px"], robot["py"] - h["py"]
        d = np.sqrt(ex**2 + ey**2)
        f = A * np.exp((robot["radius"] + h["radius"] - d) / B)
        push_x += f * ex / d
        push_y += f * ey / d
    vx = robot["vx"] + (pull_x + push_x) * dt
    vy = robot["vy"] + (pull_y + push_y) * dt
    norm = np.hypot(vx, vy)
    if norm > robot["v_pref"]:
        return vx / norm * robot["v_pref"], vy / norm * robot["v_pref"]
    return vx, vy


def _batch(b: int = 64, n: int = 6, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    u = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    node = torch.zeros(b, 7, dtype=torch.float64)
    node[:, 0:2] = 4 * u(b, 2) - 2  # robot position
    node[:, 2] = 0.3  # radius
    node[:, 3:5] = 8 * u(b, 2) - 4  # goal
    node[:, 5] = 1.0  # v_pref
    return TensorDict({
        "robot_node": node, "temporal_edges": 2 * u(b, 2) - 1,  # the robot's velocity
        "human_pos": 8 * u(b, n, 2) - 4, "human_vel": 2 * u(b, n, 2) - 1,
        "human_radius": 0.3 + 0.2 * u(b, n), "visible_masks": u(b, n) < 0.7,
    }, batch_size=[b])


def test_the_robot_sf_is_the_references_policy_on_the_humans_it_sees():
    cfg = SimConfig()
    assert (cfg.sf_A, cfg.sf_B, cfg.sf_KI, cfg.dt) == (2.0, 1.0, 1.0, 0.25)  # CN++ config.py
    td = _batch()
    got = SocialForceRobotPolicy(cfg).action(td.clone()).numpy()
    for i in range(td.batch_size[0]):
        node, vel = td["robot_node"][i].numpy(), td["temporal_edges"][i].numpy()
        robot = {"px": node[0], "py": node[1], "radius": node[2], "gx": node[3], "gy": node[4],
                 "v_pref": node[5], "vx": vel[0], "vy": vel[1]}
        humans = [{"px": p[0], "py": p[1], "radius": r}
                  for p, r, v in zip(td["human_pos"][i].numpy(), td["human_radius"][i].numpy(),
                                     td["visible_masks"][i].numpy(), strict=True) if v]
        np.testing.assert_allclose(got[i], reference_sf(robot, humans), rtol=1e-9, atol=1e-12)
    assert (np.linalg.norm(got, axis=1) <= 1.0 + 1e-12).all()  # clipped to v_pref


def test_sf_humans_do_not_see_an_invisible_robot():
    """robot.visible = False (CN++'s default and SF_no_rand's): moving the robot changes no
    human's social-force velocity; with robot_visible=True it does."""
    model = get_human_model("sf")
    g = torch.Generator().manual_seed(1)
    b, n = 4, 5
    state = {"human_pos": 4 * torch.rand(b, n, 2, generator=g) - 2,
             "human_vel": torch.rand(b, n, 2, generator=g) - 0.5,
             "human_radius": torch.full((b, n), 0.3), "human_goal": torch.zeros(b, n, 2),
             "human_v_pref": torch.ones(b, n), "robot_pos": torch.zeros(b, 2),
             "robot_vel": torch.zeros(b, 2), "robot_goal": torch.ones(b, 2)}
    moved = {**state, "robot_pos": state["human_pos"][:, 0] + 0.4}
    hidden = SimConfig(num_humans=n)
    assert not hidden.robot_visible
    assert torch.equal(model(state, hidden), model(moved, hidden))
    seen = SimConfig(num_humans=n, robot_visible=True)
    assert not torch.allclose(model(state, seen), model(moved, seen))
