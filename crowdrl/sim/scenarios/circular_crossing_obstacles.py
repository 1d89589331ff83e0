"""Circular crossing with static obstacles: CrowdNav++'s circle crossing around a few boxes.

The robot and the humans are those of the built-in ``circle_crossing`` (the same draws: robot
start and goal uniform in the arena, humans starting on the circle of radius ``6 √2`` and
crossing to the opposite side, respawning on arrival), so test case ``k`` has the same people as
circle crossing's case ``k``; no random goal changes (as the other named scenarios). Each case
adds 4 to 6 boxes (its own draws): centres uniform in the disc of radius 3.5 m, sides
``U(0.4, 1.0)`` m, turned by ``U(0, π/2)``, each keeping ``1 m`` of free space from the other
boxes and ``robot_radius + c`` (``c`` the spawn clearance) from the robot's start and goal; a
box with no clear place in ``MAX_ROUNDS`` rounds is left out. The humans' circle stays clear of
the boxes (a start or respawn is at least ``6 √2 - 2 √2`` = 5.7 m from the centre, the boxes
reach 4.2 m), which the env checks at every reset. Draws: slots 180_000 + 100 box + round (the
box), 189_000 (their number).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
from torch import Tensor

from crowdrl.sim.config import SimConfig
from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import (
    CANDIDATES,
    MAX_ROUNDS,
    Scenario,
    _crossing_arrive,
    _crossing_extent,
    _crossing_robot,
    _crossing_spawn,
    _first_valid,
    obstacle_clearance,
    register_scenario,
)
from crowdrl.sim.scenarios.common import Layout

MIN_BOXES, MAX_BOXES = 4, 6
REGION = 3.5  # m: box centres lie in this disc
SIDES = (0.4, 1.0)  # m: each side's range
FREE = 1.0  # m: free space kept between two boxes (their circumcircles)
SLOT, SLOT_COUNT = 180_000, 189_000


def _circle(cfg: SimConfig) -> SimConfig:
    """The config as the built-in circle crossing reads it (its samplers branch on the name)."""
    return replace(cfg, scenario="circle_crossing")


def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
    return _crossing_robot(rng, idx, _circle(cfg), dtype)


def corners(c: Tensor, size: Tensor, angle: Tensor) -> Tensor:
    """The counterclockwise corners ``[..., 4, 2]`` of boxes of centres ``c [..., 2]``, sides
    ``size [..., 2]`` and turns ``angle [...]`` (as `crowdrl.sim.obstacles.box`)."""
    unit = c.new_tensor([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5]])
    local = unit * size.unsqueeze(-2)  # [..., 4, 2]
    cos, sin = torch.cos(angle).unsqueeze(-1), torch.sin(angle).unsqueeze(-1)
    x = cos * local[..., 0] - sin * local[..., 1]
    y = sin * local[..., 0] + cos * local[..., 1]
    return c.unsqueeze(-2) + torch.stack((x, y), -1)


def obstacles(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype, *,
              boxes: tuple[int, int] = (MIN_BOXES, MAX_BOXES)) -> Layout:
    """``boxes`` (4 to 6) boxes per env ``[b, 6, 4, 2]`` / ``[b, 6]`` (unused slots: count 0),
    placed one after the other by rejection sampling against the robot's start and goal (the
    robot's own draws, so the env's robot is the same) and the boxes before."""
    b, dev = idx.shape[0], idx.device
    lo_n, hi_n = boxes
    if not 0 <= lo_n <= hi_n <= MAX_BOXES:
        raise ValueError(f"boxes must satisfy 0 <= low <= high <= {MAX_BOXES}, got {boxes}")
    start, goal, _ = robot(rng, idx, cfg, dtype)
    keep = cfg.robot_radius + obstacle_clearance(cfg)
    n_boxes = lo_n + (rng.uniform(idx, (1,), SLOT_COUNT, dtype)[:, 0]
                      * (hi_n - lo_n + 1)).long().clamp_max(hi_n - lo_n)
    centre = torch.zeros(b, MAX_BOXES, 2, dtype=dtype, device=dev)
    reach = torch.zeros(b, MAX_BOXES, dtype=dtype, device=dev)  # circumradius (0: no box)
    verts = torch.zeros(b, MAX_BOXES, 4, 2, dtype=dtype, device=dev)
    placed = torch.zeros(b, MAX_BOXES, dtype=torch.bool, device=dev)
    lo, hi = SIDES
    for j in range(MAX_BOXES):
        todo = n_boxes > j
        for r in range(MAX_ROUNDS):
            u = rng.uniform(idx, (CANDIDATES, 5), SLOT + 100 * j + r, dtype)
            ang, dist = u[..., 0] * 2 * math.pi, REGION * torch.sqrt(u[..., 1])
            c = torch.stack((dist * torch.cos(ang), dist * torch.sin(ang)), -1)  # [b, C, 2]
            size = lo + (hi - lo) * u[..., 2:4]
            rad = 0.5 * torch.linalg.vector_norm(size, dim=-1)  # [b, C]
            ok = torch.ones_like(rad, dtype=torch.bool)
            for p in (start, goal):
                ok &= torch.linalg.vector_norm(c - p[:, None], dim=-1) > rad + keep
            gap = torch.linalg.vector_norm(c[:, :, None] - centre[:, None], dim=-1)  # [b, C, J]
            clash = (gap < rad[..., None] + reach[:, None] + FREE) & placed[:, None]
            ok &= ~clash.any(-1)
            pick, found = _first_valid(torch.cat((c, size, u[..., 4:5] * (math.pi / 2)), -1),
                                       ok)
            take = todo & found & ~placed[:, j]
            centre[:, j] = torch.where(take[:, None], pick[:, :2], centre[:, j])
            reach[:, j] = torch.where(take, 0.5 * torch.linalg.vector_norm(pick[:, 2:4], dim=-1),
                                      reach[:, j])
            verts[:, j] = torch.where(take[:, None, None],
                                      corners(pick[:, :2], pick[:, 2:4], pick[:, 4]), verts[:, j])
            placed[:, j] |= take
            if bool((placed[:, j] | ~todo).all()):
                break
    return verts, torch.where(placed, 4, 0)


def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
          dtype: torch.dtype, layout: Layout | None = None) -> dict[str, Tensor]:
    """Circle crossing's humans (their circle is clear of the boxes; the env checks it)."""
    return _crossing_spawn(rng, idx, _circle(cfg), robot_pos, robot_goal, dtype)


def arrive(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
    """Circle crossing's arrivals (a respawn on the circle, or a new goal for a unicycle)."""
    _crossing_arrive(rng, state, which, _circle(cfg))


register_scenario(Scenario("circular_crossing_obstacles", robot, spawn, arrive,
                           lambda cfg: _crossing_extent(_circle(cfg)), goal_changes=False,
                           obstacles=obstacles))
