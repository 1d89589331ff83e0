"""Shared pieces of the named scenarios (:mod:`crowdrl.sim.scenarios`): scene sizes that grow with
the crowd, a fixed robot, clear placement by rejection sampling, the traffic re-entry rule, and
fixed obstacle layouts.

All of it is torch only (any device); the draws come from the per-env
:class:`~crowdrl.sim.rng.BatchRNG` with the calling scenario's slot numbers. The clearance rule
is the built-in scenarios' one: a start keeps ``r_i + r_j + c`` from every other human's start
and ``r_i + r_robot + c`` from the robot's start and goal, ``c = cfg.effective_spawn_clearance``;
in a scene with obstacles also ``r_i + c`` from every obstacle
(:func:`crowdrl.sim.scenario.obstacle_clearance`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from crowdrl.sim.obstacles import circles_clear, make_layout
from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import (
    CANDIDATES,
    MAX_ROUNDS,
    SLOT_ATTR,
    ObstacleSampler,
    Scenario,
    _first_valid,
    _sq_dist,
    obstacle_clearance,
    sample_attributes,
)

if TYPE_CHECKING:
    from crowdrl.sim.config import SimConfig

Layout = tuple[Tensor, Tensor]  # (obstacles [b, P, V, 2], obstacle_vertices [b, P])

AREA_PER_SPACING2 = 2.0  # free area per human, in units of spacing**2 (RSA jams near 1.4)


def spacing(cfg: SimConfig) -> float:
    """Largest centre distance the clearance rule can ask between two humans: ``2 r_max + c``."""
    r_max = cfg.human_radius_range[1] if cfg.randomize_attributes else cfg.human_radius
    return 2.0 * r_max + cfg.effective_spawn_clearance


def crowd_area(cfg: SimConfig) -> float:
    """Area (m²) that ``num_humans`` humans need to be placed clear of each other quickly."""
    return cfg.num_humans * AREA_PER_SPACING2 * spacing(cfg) ** 2


def fixed_robot(start: tuple[float, float], goal: tuple[float, float], idx: Tensor,
                dtype: torch.dtype) -> tuple[Tensor, Tensor, Tensor]:
    """The same robot start and goal ``[b, 2]`` in every env, heading ``[b]`` towards the goal."""
    b = idx.shape[0]
    pos = torch.tensor(start, dtype=dtype, device=idx.device).expand(b, 2).clone()
    goal_t = torch.tensor(goal, dtype=dtype, device=idx.device).expand(b, 2).clone()
    theta = math.atan2(goal[1] - start[1], goal[0] - start[0])
    return pos, goal_t, torch.full((b,), theta, dtype=dtype, device=idx.device)


def place_clear(
    rng: BatchRNG, idx: Tensor, cfg: SimConfig, slot: int, radius: Tensor, robot_pos: Tensor,
    robot_goal: Tensor, propose: Callable[[Tensor], Tensor], draws: int,
    layout: Layout | None = None,
) -> Tensor:
    """Starts ``[b, N, 2]`` clear of each other, of the robot and of the obstacles ``layout``
    (the module's rule).

    Round ``r`` draws ``CANDIDATES`` proposals per pending human from slot ``slot + r``
    (``propose``: uniforms ``[P, C, draws]`` -> points ``[P, C, 2]``) and keeps the first clear
    one; a human whose choice clashes with a lower-indexed human's choice of the same round
    retries, as :func:`crowdrl.sim.scenario.place_humans` does. After ``MAX_ROUNDS`` the last
    proposal is taken (a scene too dense for its area; the scenarios size their areas so that
    it does not happen; with obstacles the env then refuses the scene, ValueError).
    """
    b, n = radius.shape
    dev, dt = radius.device, radius.dtype
    c = cfg.effective_spawn_clearance
    margin = obstacle_clearance(cfg)
    lim_hh = (radius[:, :, None] + radius[:, None, :] + c) ** 2  # [b, N, N]
    lim_hr = (radius + cfg.robot_radius + c) ** 2  # [b, N]
    lower = torch.ones(n, n, dtype=torch.bool, device=dev).tril(-1)
    humans = torch.arange(n, device=dev)
    elems = torch.arange(CANDIDATES * draws, device=dev)
    pos = torch.zeros(b, n, 2, dtype=dt, device=dev)
    pending = torch.ones(b, n, dtype=torch.bool, device=dev)
    for r in range(MAX_ROUNDS):
        e, i = pending.nonzero(as_tuple=True)
        u = rng.uniform_at(idx[e], i[:, None] * elems.numel() + elems, slot + r, dt)
        p = propose(u.view(-1, CANDIDATES, draws))  # [P, C, 2]
        bad = torch.zeros(p.shape[:-1], dtype=torch.bool, device=dev)
        for pt in (robot_pos, robot_goal):
            d = p - pt[e].unsqueeze(-2)
            bad = bad | ((d * d).sum(-1) < lim_hr[e, i].unsqueeze(-1))
        if layout is not None:
            verts, counts = layout
            bad = bad | ~circles_clear(p, radius[e, i].unsqueeze(-1), verts[e], counts[e],
                                       margin)
        placed = (~pending[e] & (humans != i[:, None])).unsqueeze(-2)  # [P, 1, N]
        bad = bad | ((_sq_dist(p, pos[e]) < lim_hh[e, i].unsqueeze(-2)) & placed).any(-1)
        valid = ~bad
        last = r == MAX_ROUNDS - 1
        if last:
            valid = valid | ~valid.any(-1, keepdim=True)
        chosen, ok = _first_valid(p, valid)
        ok_all = torch.zeros(b, n, dtype=torch.bool, device=dev)
        ok_all[e, i] = ok
        pts = torch.zeros(b, n, 2, dtype=dt, device=dev)
        pts[e, i] = chosen
        d = pts[:, :, None] - pts[:, None, :]
        clash = (((d * d).sum(-1) < lim_hh) & lower & ok_all[:, None, :]).any(-1)  # [b, N]
        accept = ok if last else ok & ~clash[e, i]
        pos[e[accept], i[accept]] = chosen[accept]
        pending[e[accept], i[accept]] = False
        if not bool(pending.any()):
            break
    return pos


def spawn_clear(
    rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal: Tensor,
    dtype: torch.dtype, *, slot: int, propose: Callable[[Tensor], Tensor], draws: int,
    layout: Layout | None = None,
) -> dict[str, Tensor]:
    """Attributes (``randomize_attributes`` as everywhere), clear starts (of the obstacles
    ``layout`` too), velocity 0; the goal is left at the start for the scenario to set."""
    radius, v_pref = sample_attributes(rng, idx, cfg, SLOT_ATTR, dtype)
    pos = place_clear(rng, idx, cfg, slot, radius, robot_pos, robot_goal, propose, draws,
                      layout)
    return {"human_pos": pos, "human_goal": pos.clone(), "human_vel": torch.zeros_like(pos),
            "human_radius": radius, "human_v_pref": v_pref}


def requeue(state: dict[str, Tensor], which: Tensor, cfg: SimConfig, *, entry_x: float,
            half_height: float) -> None:
    """Traffic re-entry, in place: the humans ``which`` that reached the far end go back to the
    start side behind everyone, ``x = max(entry_x, max_j x_j + s, x_robot + s) + k s`` (``s``
    = :func:`spacing`, ``k`` their rank among the envs' arrivals of this step), their ``y`` kept
    (clipped to the band), goal and velocity unchanged. Deterministic: no draws."""
    if not bool(which.any()):
        return
    s = spacing(cfg)
    pos = state["human_pos"]
    back = torch.maximum(pos[..., 0].max(-1).values, state["robot_pos"][:, 0]) + s
    back = back.clamp_min(entry_x)  # [B]
    rank = (which.cumsum(-1) - 1).to(pos.dtype)
    x = back[:, None] + rank * s
    y = pos[..., 1].clamp(-half_height, half_height)
    state["human_pos"] = torch.where(which[..., None], torch.stack((x, y), -1), pos)


TRAFFIC_LENGTH, TRAFFIC_HEIGHT = 14.0, 3.0  # social-jym's traffic_length, traffic_height


def traffic(name: str, *, robot_start: tuple[float, float], robot_goal: tuple[float, float],
            x0: float, min_width: float, slot: int) -> Scenario:
    """A traffic scenario: humans start uniformly in the band ``|y| <= H/2``,
    ``x ∈ [x0, x0 + W]``, ``W = max(min_width, crowd_area / H)`` (the band grows with the crowd),
    walk straight to ``(-L/2 - 3, y0)`` and re-enter behind everyone on arrival
    (:func:`requeue` at ``x >= L/2``); the robot goes from ``robot_start`` to ``robot_goal``.
    No random goal changes. ``L, H`` = ``TRAFFIC_LENGTH, TRAFFIC_HEIGHT``."""
    length, height = TRAFFIC_LENGTH, TRAFFIC_HEIGHT

    def width(cfg: SimConfig) -> float:
        return max(min_width, crowd_area(cfg) / height)

    def robot(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype):
        return fixed_robot(robot_start, robot_goal, idx, dtype)

    def spawn(rng: BatchRNG, idx: Tensor, cfg: SimConfig, robot_pos: Tensor, robot_goal_: Tensor,
              dtype: torch.dtype) -> dict[str, Tensor]:
        w = width(cfg)

        def propose(u: Tensor) -> Tensor:
            return torch.stack((x0 + u[..., 0] * w, (u[..., 1] - 0.5) * height), -1)

        h = spawn_clear(rng, idx, cfg, robot_pos, robot_goal_, dtype, slot=slot,
                        propose=propose, draws=2)
        y = h["human_pos"][..., 1]
        h["human_goal"] = torch.stack((torch.full_like(y, -length / 2 - 3), y), -1)
        return h

    def arrive(rng: BatchRNG, state: dict[str, Tensor], which: Tensor, cfg: SimConfig) -> None:
        requeue(state, which, cfg, entry_x=length / 2, half_height=height / 2)

    def extent(cfg: SimConfig) -> float:
        return max(length / 2 + 3, x0 + width(cfg)) + 0.5

    return Scenario(name, robot, spawn, arrive, extent, goal_changes=False)


def fixed_layout(polygons: Callable[[SimConfig], list], *, num_polygons: int | None = None,
                 max_vertices: int | None = None) -> ObstacleSampler:
    """An obstacle hook (``Scenario.obstacles``) giving every env the same layout: the polygons
    ``polygons(cfg)`` (vertex lists, counterclockwise; two vertices: a wall segment), padded to
    ``num_polygons`` x ``max_vertices`` (`crowdrl.sim.obstacles.make_layout`). No draws."""

    def sample(rng: BatchRNG, idx: Tensor, cfg: SimConfig, dtype: torch.dtype) -> Layout:
        verts, counts = make_layout(polygons(cfg), num_polygons=num_polygons,
                                    max_vertices=max_vertices, dtype=dtype, device=idx.device)
        b = idx.shape[0]
        return verts.expand(b, *verts.shape).clone(), counts.expand(b, *counts.shape).clone()

    return sample
