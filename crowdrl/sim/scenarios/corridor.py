"""Corridor: the robot walks down a corridor in which humans walk both ways.

Geometry: two walls (wall segments) ``y = ±W/2``, ``W = 5 m``, running ``x ∈ [-L'/2 - 2,
L'/2 + 2]``. The humans start uniformly in the corridor's free band (``|y| <= W/2 - r_max -
c``, ``c`` the spawn clearance, so every start keeps ``r + c`` from the walls) over
``x ∈ [-L'/2, L'/2]``, ``L' = max(L, crowd_area / band)``, ``L = 14`` (the corridor grows with
the crowd); each one walks towards the corridor's end on its side of travel, ``(±L'/2, y0)``
(the direction drawn per human, half each way on average), and turns back on arrival (its goal's
``x`` flips). The robot starts at ``(-L/2 + 1, 0)`` = ``(-6, 0)`` and goes to ``(6, 0)``. No
random goal changes. Torch only; draws: slots 160_000 + round (starts), 162_000 (directions).
"""

from __future__ import annotations

import torch
from torch import Tensor

from crowdrl.sim.config import SimConfig
from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import Scenario, obstacle_clearance, register_scenario
from crowdrl.sim.scenarios.common import (
    Layout,
    crowd_area,
    fixed_layout,
    fixed_robot,
    spawn_clear,
)

WIDTH, LENGTH = 5.0, 14.0  # m: the corridor's width; the robot's stretch of it
SLOT, SLOT_DIR = 160_000, 162_000


def band(cfg: SimConfig) -> float:
    """Half-height of the band where human starts keep ``r_max + c`` from both walls."""
    r_max = cfg.human_radius_range[1] if cfg.randomize_attributes else cfg.human_radius
    return max(WIDTH / 2 - r_max - obstacle_clearance(cfg), 0.05)


def length(cfg: SimConfig) -> float:
    """Length of the corridor the humans use (grows with the crowd)."""
    return max(LENGTH, crowd_area(cfg) / (2 * band(cfg)))


def walls(cfg: SimConfig) -> list[list[tuple[float, float]]]:
    """The two walls as wall segments."""
    x = length(cfg) / 2 + 2.0
    return [[(-x, -WIDTH / 2), (x, -WIDTH / 2)], [(x, WIDTH / 2), (-x, WIDTH / 2)]]


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    return fixed_robot((-LENGTH / 2 + 1, 0.0), (LENGTH / 2 - 1, 0.0), idx, dtype)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype, layout: Layout | None = None) -> dict[str, Tensor]:
    half, h = length(cfg) / 2, band(cfg)

    def propose(u: Tensor) -> Tensor:
        return torch.stack(((u[..., 0] * 2 - 1) * half, (u[..., 1] * 2 - 1) * h), -1)

    out = spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=SLOT, propose=propose,
                      draws=2, layout=layout)
    y = out["human_pos"][..., 1]
    side = torch.where(rng.uniform(idx, (cfg.num_humans,), SLOT_DIR, dtype) < 0.5, 1.0, -1.0)
    out["human_goal"] = torch.stack((side.to(dtype) * half, y), -1)
    return out


def turn_back(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """Arrived humans walk back to the other end (their goal's ``x`` flips)."""
    g = state["human_goal"]
    flipped = torch.stack((-g[..., 0], g[..., 1]), -1)
    state["human_goal"] = torch.where(which[..., None], flipped, g)


register_scenario(Scenario("corridor", robot, spawn, turn_back,
                           lambda cfg: length(cfg) / 2 + 2.0, goal_changes=False,
                           obstacles=fixed_layout(walls, num_polygons=2, max_vertices=2)))
