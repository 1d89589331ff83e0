"""Robot crowding: the robot crosses a square of standing humans.

Geometry (social-jym's side ``S = 14``): the humans stand uniformly in the square
``[-S'/2, S'/2]²``, ``S' = max(S, sqrt(crowd_area))`` (the square grows with the crowd), clear of
each other and of the robot's start and goal; each one's goal is its own start, so it stands
(with ``robot_visible=True`` it steps aside and walks back). The robot starts at
``(S'/2 - 1, 0)`` and goes to ``(-S'/2 - 1, 0)``, through the crowd. Nobody ever arrives
anywhere new: no respawns, no random goal changes. Torch only (the native scenario backend
serves the built-in scenarios); draws: slots 130_000 + round.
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

SIDE = 14.0
SLOT = 130_000


def side(cfg: SimConfig) -> float:
    """Side of the crowd's square (grows with the crowd)."""
    return max(SIDE, math.sqrt(crowd_area(cfg)))


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    s = side(cfg)
    return fixed_robot((s / 2 - 1, 0.0), (-s / 2 - 1, 0.0), idx, dtype)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype) -> dict[str, Tensor]:
    s = side(cfg)
    return spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=SLOT,
                       propose=lambda u: (u - 0.5) * s, draws=2)  # goal = start


def stay(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """The humans stand on their goals: nothing happens."""


register_scenario(Scenario("robot_crowding", robot, spawn, stay, lambda cfg: side(cfg) / 2 + 1.5,
                           goal_changes=False))
