"""Doorway: the robot passes a door in a wall that humans cross both ways.

Geometry: a wall along ``x = 0`` with a door gap of ``D = 2 m`` around the origin (two wall
segments, from ``y = ±D/2`` to ``±20 m``, long enough that going round is no option). The
humans start uniformly in two rooms beside the wall, ``|x| ∈ [1, 1 + W]``, ``|y| <= H/2``,
``H = 8``, ``W = max(5, crowd_area / 2H)`` (the rooms grow with the crowd), clear of each other,
of the robot and of the wall; each one walks to the mirror point of its start through the
origin, ``goal = -start``, i.e. through the door, and back again on arrival (``goal <- -goal``).
The robot starts at ``(-6, 0)`` and goes to ``(6, 0)``, through the door. No random goal
changes. Torch only; draws: slots 170_000 + round (starts).
"""

from __future__ import annotations

import torch
from torch import Tensor

from crowdrl.sim.config import SimConfig
from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import Scenario, register_scenario
from crowdrl.sim.scenarios.common import (
    Layout,
    crowd_area,
    fixed_layout,
    fixed_robot,
    spawn_clear,
)

DOOR, WALL, HEIGHT, GAP = 2.0, 20.0, 8.0, 1.0  # m: door width, wall reach, room height, x0
SLOT = 170_000


def room_width(cfg: SimConfig) -> float:
    """Width of each room the humans start in (grows with the crowd)."""
    return max(5.0, crowd_area(cfg) / (2 * HEIGHT))


def walls(cfg: SimConfig) -> list[list[tuple[float, float]]]:
    """The wall on both sides of the door, as wall segments."""
    return [[(0.0, DOOR / 2), (0.0, WALL)], [(0.0, -WALL), (0.0, -DOOR / 2)]]


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    return fixed_robot((-6.0, 0.0), (6.0, 0.0), idx, dtype)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype, layout: Layout | None = None) -> dict[str, Tensor]:
    w = room_width(cfg)

    def propose(u: Tensor) -> Tensor:
        side = torch.where(u[..., 0] < 0.5, -1.0, 1.0).to(u.dtype)
        x = side * (GAP + w * (2 * u[..., 0] - (side > 0).to(u.dtype)).abs())
        return torch.stack((x, (u[..., 1] - 0.5) * HEIGHT), -1)

    out = spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=SLOT, propose=propose,
                      draws=2, layout=layout)
    out["human_goal"] = -out["human_pos"]
    return out


def turn_back(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """Arrived humans head back through the door (the goal's mirror point)."""
    g = state["human_goal"]
    state["human_goal"] = torch.where(which[..., None], -g, g)


register_scenario(Scenario("doorway", robot, spawn, turn_back,
                           lambda cfg: max(GAP + room_width(cfg), HEIGHT / 2) + 1.0,
                           goal_changes=False,
                           obstacles=fixed_layout(walls, num_polygons=2, max_vertices=2)))
