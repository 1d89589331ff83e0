"""Delayed circular crossing: circular crossing where each human waits before it sets off.

Geometry (social-jym's radius ``R = 7``): ``R' = max(R, N s / (2π · 0.6))`` (``s`` =
:func:`~crowdrl.sim.scenarios.common.spacing`; the circle grows with the crowd so that the
starts fill at most 60% of it). Human ``i`` starts at angle ``U(0, 2π)``, at distance
``R' + U(-0.1, 0.5)`` from the centre, clear of the others' starts and of the robot; its goal is
the opposite point of the circle, ``-R' · start / |start|``. It stands still until its start
time ``human_start_time[i] = dt · U{0, ..., round(5 s / dt)}`` (uniform on the step grid from 0
to 5 s; the simulator holds a human while ``time < human_start_time``) and then crosses. On
arrival it turns back to the mirror point (``goal <- -goal``, no new delay). The robot starts at
``(0, -R')`` and goes to ``(0, R')``. No random goal changes. Torch only (the native scenario
backend serves the built-in scenarios); draws: slots 140_000 + round (starts), 142_000 (delays).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import Scenario, register_scenario
from crowdrl.sim.scenarios.common import fixed_robot, spacing, spawn_clear

if TYPE_CHECKING:
    from crowdrl.sim.config import SimConfig

RADIUS = 7.0
MAX_DELAY = 5.0  # s (social-jym's max_cc_delay)
FILL = 0.6  # at most this fraction of the circle is taken by the humans' spacing
SLOT, SLOT_DELAY = 140_000, 142_000


def radius(cfg: SimConfig) -> float:
    """Radius of the crossing circle (grows with the crowd)."""
    return max(RADIUS, cfg.num_humans * spacing(cfg) / (2 * math.pi * FILL))


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    r = radius(cfg)
    return fixed_robot((0.0, -r), (0.0, r), idx, dtype)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype) -> dict[str, Tensor]:
    r = radius(cfg)

    def propose(u: Tensor) -> Tensor:
        ang, dist = u[..., 0] * 2 * math.pi, r - 0.1 + 0.6 * u[..., 1]
        return torch.stack((dist * torch.cos(ang), dist * torch.sin(ang)), -1)

    h = spawn_clear(rng, idx, cfg, robot_pos, robot_goal, dtype, slot=SLOT, propose=propose,
                    draws=2)
    p = h["human_pos"]
    h["human_goal"] = -r * p / torch.linalg.vector_norm(p, dim=-1, keepdim=True)
    steps = round(MAX_DELAY / cfg.dt)
    u = rng.uniform(idx, (cfg.num_humans,), SLOT_DELAY, dtype)
    h["human_start_time"] = torch.floor(u * (steps + 1)).clamp_max(steps) * cfg.dt
    return h


def turn_back(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """Arrived humans head back to the point they came from (the goal's mirror)."""
    g = state["human_goal"]
    state["human_goal"] = torch.where(which[..., None], -g, g)


register_scenario(Scenario("delayed_circular_crossing", robot, spawn, turn_back,
                           lambda cfg: radius(cfg) + 1.0, goal_changes=False,
                           human_keys=("human_start_time",)))
