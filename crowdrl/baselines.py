"""Non-learning robot baselines usable as ``policy`` in ``crowdrl.evaluate`` (``td -> td``).

Each reads the observation (``robot_node``, ``temporal_edges``, ``human_pos``, ``human_vel``,
``human_radius``, ``visible_masks``, and in a scene with static obstacles the map
``obstacles`` / ``obstacle_vertices``), writes a holonomic ``"action"`` ``(vx, vy)`` ``[B, 2]``
and is vectorised over the batch. They need ``kinematics="holonomic"``. The ORCA robot avoids
the obstacles as RVO2 does (its obstacle lines), the social-force robot feels their wall term;
the goal-seeking one ignores them.

Difference from the reference (CN++ ``robot.policy = 'orca' / 'social_force'``): the reference
robot also sees invisible humans at their dead-reckoned belief (``last_human_states``); here
invisible humans are masked out, so the robot uses only what it can currently see.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from crowdrl.sim.config import SimConfig
from crowdrl.sim.geometry import preferred_velocity
from crowdrl.sim.orca import orca_velocities
from crowdrl.sim.social_force import social_force_velocities

__all__ = ["BASELINES", "GoalSeekingPolicy", "OrcaRobotPolicy", "SocialForceRobotPolicy",
           "make_baseline"]


def _agents(td: TensorDictBase) -> dict[str, torch.Tensor]:
    """Robot (agent 0) and humans (agents 1..N) stacked as ``[B, 1 + N, ...]``."""
    node = td.get("robot_node")
    hpos, hvel, hrad = td.get("human_pos"), td.get("human_vel"), td.get("human_radius")
    vis = td.get("visible_masks")
    one = torch.ones_like(vis[:, :1])
    return {
        "robot_pos": node[:, 0:2], "robot_goal": node[:, 3:5], "v_pref": node[:, 5],
        "pos": torch.cat((node[:, None, 0:2], hpos), 1),
        "vel": torch.cat((td.get("temporal_edges")[:, None], hvel.to(node.dtype)), 1),
        "radius": torch.cat((node[:, 2:3], hrad.to(node.dtype)), 1),
        "mask": torch.cat((one, vis), 1),
    }


def _check(cfg: SimConfig) -> SimConfig:
    if cfg.kinematics != "holonomic":
        raise ValueError("the robot baselines produce holonomic (vx, vy) actions only")
    return cfg


class OrcaRobotPolicy:
    """The robot as an ORCA agent (RVO2 ``doStep``, as the reference's ``robot.policy='orca'``).

    Preferred velocity: unit vector to the goal (the raw vector within 1 m), max speed
    ``v_pref``, radius ``r + 0.01 + safety_space``; the visible humans are the other agents
    (their radius ``+ 0.01 + safety_space``, preferred velocity 0, max speed 1); time horizon 5
    (also RVO2's ``timeHorizonObst`` for the static obstacles of the observation, if any),
    neighbour distance 10, all neighbours.

    ``human_radius``: ``None`` uses the observed radii; a float uses that radius for every
    human. The reference's RVO2 simulator sets agent radii only when it is built (its first
    call, where unseen humans have the placeholder radius 0.3) and then only updates positions
    and velocities, so ``human_radius=0.3`` approximates that quirk.
    """

    def __init__(self, cfg: SimConfig | None = None, *, time_horizon: float = 5.0,
                 neighbor_dist: float = 10.0, human_radius: float | None = None) -> None:
        self.cfg = _check(cfg if cfg is not None else SimConfig())
        self.time_horizon, self.neighbor_dist = time_horizon, neighbor_dist
        self.human_radius = human_radius
        self._layout: tuple[torch.Tensor, ...] | None = None  # (raw layout, counts, processed)

    def _obstacles(self, td: TensorDictBase, dtype: torch.dtype) -> dict[str, object]:
        """The observed static obstacles as `orca_velocities` keywords, processed for ORCA
        (`crowdrl.sim.orca_obstacles.process_obstacles`) only for the envs whose layout changed
        since the last call (a reset); nothing without obstacles."""
        if "obstacles" not in td.keys():
            return {}
        from crowdrl.sim.orca_obstacles import process_obstacles

        verts, counts = td.get("obstacles"), td.get("obstacle_vertices")
        last = self._layout
        if last is None or last[0].shape != verts.shape or last[2].count.shape[0] != len(verts):
            proc = process_obstacles(verts, counts, dtype=dtype)
        else:
            changed = (verts != last[0]).flatten(1).any(1) | (counts != last[1]).any(1)
            idx = changed.nonzero().squeeze(1)
            proc = last[2]
            if idx.numel():
                proc = proc.put(idx, process_obstacles(verts[idx], counts[idx], dtype=dtype))
        self._layout = (verts.clone(), counts.clone(), proc)
        return {"obstacles": proc}

    def action(self, td: TensorDictBase) -> torch.Tensor:
        """ORCA velocity of the robot ``[B, 2]``."""
        a = _agents(td)
        pos = a["pos"]
        pref = torch.zeros_like(pos)
        pref[:, 0] = preferred_velocity(a["robot_pos"], a["robot_goal"])
        max_speed = torch.ones_like(a["radius"])
        max_speed[:, 0] = a["v_pref"]
        pad = 0.01 + self.cfg.orca_safety_space
        radius = a["radius"]
        if self.human_radius is not None:
            radius = radius.clone()
            radius[:, 1:] = self.human_radius
        new = orca_velocities(
            pos, a["vel"], pref, radius + pad, max_speed,
            neighbor_dist=self.neighbor_dist, max_neighbors=pos.shape[1] - 1,
            time_horizon=self.time_horizon, dt=self.cfg.dt, mask=a["mask"],
            **self._obstacles(td, pos.dtype))
        return new[:, 0]

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", self.action(td))
        return td


class SocialForceRobotPolicy:
    """The robot driven by the reference's isotropic social force from the visible humans.

    ``v' = v + dt (KI (v_des - v) + sum_j A exp((r + r_j - d_j) / B) e_j)``, clipped to
    ``v_pref``; ``v_des`` = unit vector to the goal times ``v_pref`` (A 2, B 1, KI 1).
    """

    def __init__(self, cfg: SimConfig | None = None) -> None:
        self.cfg = _check(cfg if cfg is not None else SimConfig())

    def action(self, td: TensorDictBase) -> torch.Tensor:
        """Social-force velocity of the robot ``[B, 2]``."""
        a = _agents(td)
        pos, cfg = a["pos"], self.cfg
        goal = pos.clone()  # humans' goals are unknown and unused (only the robot is active)
        goal[:, 0] = a["robot_goal"]
        v_pref = torch.ones_like(a["radius"])
        v_pref[:, 0] = a["v_pref"]
        active = torch.zeros_like(a["mask"])
        active[:, 0] = True
        new = social_force_velocities(pos, a["vel"], goal, a["radius"], v_pref, A=cfg.sf_A,
                                      B=cfg.sf_B, KI=cfg.sf_KI, dt=cfg.dt, mask=a["mask"],
                                      active=active, obstacles=td.get("obstacles", None),
                                      obstacle_vertices=td.get("obstacle_vertices", None))
        return new[:, 0]

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        td.set("action", self.action(td))
        return td


class GoalSeekingPolicy:
    """Straight at the goal at ``v_pref`` (from ``robot_node``), ignoring humans."""

    def __init__(self, cfg: SimConfig | None = None) -> None:
        self.cfg = _check(cfg if cfg is not None else SimConfig())

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        node = td.get("robot_node")
        d = node[:, 3:5] - node[:, 0:2]
        n = torch.linalg.vector_norm(d, dim=-1, keepdim=True).clamp_min(1e-9)
        td.set("action", d / n * node[:, 5:6])
        return td


BASELINES = {"orca": OrcaRobotPolicy, "sf": SocialForceRobotPolicy, "goal": GoalSeekingPolicy}


def make_baseline(name: str, cfg: SimConfig | None = None):
    """A baseline policy by name: ``"orca"``, ``"sf"`` or ``"goal"``."""
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; choose from {tuple(BASELINES)}")
    return BASELINES[name](cfg)
