"""Crowd navigation: the robot crosses a disc where humans wander in all directions.

Geometry (social-jym's radius ``R = 7``): ``R' = max(R, sqrt(crowd_area / π))`` (the disc grows
with the crowd). Humans start uniformly (by area) in the disc of radius ``R'``, clear of each
other and of the robot. Each one's goal, at the start and again whenever it arrives, is drawn
"ahead" of where it is: at angle ``atan2(p) + U(-π/4, π/4)`` and distance ``U(0, R')`` from the
centre (``p`` its current position), so the crowd keeps moving in every direction. The robot
starts at ``(0, -R')`` and goes to ``(0, R')``. No random goal changes. Torch only (the native
scenario backend serves the built-in scenarios); draws: slots 150_000 + round (starts), 152_000
(first goals), 153_000 (new goals, one draw per human and step).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import Scenario, register_scenario
from crowdrl.sim.scenarios.common import crowd_area, fixed_robot, spawn_clear

if TYPE_CHECKING:
    from crowdrl.sim.config import SimConfig

RADIUS = 7.0
SLOT, SLOT_GOAL, SLOT_NEW_GOAL = 150_000, 152_000, 153_000


def radius(cfg: SimConfig) -> float:
    """Radius of the crowd's disc (grows with the crowd)."""
    return max(RADIUS, math.sqrt(crowd_area(cfg) / math.pi))


def goal_ahead(pos: Tensor, u: Tensor, r: float) -> Tensor:
    """Goals ``[..., 2]`` at angle ``atan2(pos) ± π/4``, distance ``U(0, r)`` (``u [..., 2]``)."""
    ang = torch.atan2(pos[..., 1], pos[..., 0]) + (u[..., 0] - 0.5) * (math.pi / 2)
    dist = u[..., 1] * r
    return torch.stack((dist * torch.cos(ang), dist * torch.sin(ang)), -1)


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    r = radius(cfg)
    return fixed_robot((0.0, -r), (0.0, r), idx, dtype)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype) -> dict[str, Tensor]:
    r = radius(cfg)

    def propose(u: Tensor) -> Tensor:
        ang, dist = u[..., 0] * 2 * math.pi, r * torch.sqrt(u[..., 1])
        return torch.stack((dist * torch.cos(ang), dist * torch.sin(ang)), -1)

    h = spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=SLOT, propose=propose,
                    draws=2)
    u = rng.uniform(idx, (cfg.num_humans, 2), SLOT_GOAL, dtype)
    h["human_goal"] = goal_ahead(h["human_pos"], u, r)
    return h


def new_goal(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """Arrived humans get a new goal ahead of them (this step's draws of their env)."""
    env = torch.nonzero(which.any(-1)).squeeze(-1)
    if env.numel() == 0:
        return
    pos = state["human_pos"][env]
    u = rng.uniform(env, (cfg.num_humans, 2), SLOT_NEW_GOAL, pos.dtype)
    fresh = torch.where(which[env][..., None], goal_ahead(pos, u, radius(cfg)),
                        state["human_goal"][env])
    state["human_goal"] = state["human_goal"].index_put((env,), fresh)


register_scenario(Scenario("crowd_navigation", robot, spawn, new_goal,
                           lambda cfg: radius(cfg) + 1.0, goal_changes=False))
