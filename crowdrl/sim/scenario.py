"""Scenario logic (where agents start, where they go), separate from the physics.

Two scenarios share one interface: ``circle_crossing`` (CrowdNav++ default: humans start on a
circle of radius 6*sqrt(2) and cross to the opposite side) and ``square_crossing`` (CrowdNav:
humans cross between the left and right halves of a square). All draws come from the
per-environment :class:`~crowdrl.sim.rng.BatchRNG`, with fixed ``slot`` numbers per call site, so
an episode depends only on its own key. Rejection sampling draws ``CANDIDATES`` proposals per
round and keeps the first that passes, as the reference's ``while True`` loops do.

On CPU (float32 / float64) :func:`sample_attributes`, :func:`sample_robot` and
:func:`place_humans` run the C++ port of this code (:mod:`crowdrl.sim.scenario_native`: the same
draws and decisions, differing from the torch code here only by the last ulp of sin / cos); the
torch code is the CUDA path and runs everywhere with ``CROWDRL_SCENARIO_NATIVE=0``.

**Scenario registry.** ``cfg.scenario`` names a :class:`Scenario` of :data:`SCENARIOS`: its robot
sampler, its human spawner, what happens when a human reaches its goal, whether CN++'s random
goal changes apply, and its drawing extent. The two crossings above are registered at the end of
this file; the field's named scenarios are one file each in :mod:`crowdrl.sim.scenarios`, and a
plugin adds one with ``register_scenario(Scenario("my_scene", ...))``. The env and the simulator
call only :func:`sample_obstacles`, :func:`sample_robot`, :func:`spawn_humans` and
:func:`arrive_humans`, which dispatch. A scenario with static obstacles has an ``obstacles``
hook (a fixed layout or one sampled per case, `crowdrl.sim.obstacles`'s padded polygons); its
humans, robot start and goal keep :func:`obstacle_clearance` from them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from crowdrl.registry import add, lookup
from crowdrl.sim import scenario_native
from crowdrl.sim.rng import BatchRNG

if TYPE_CHECKING:  # (SimConfig.validate looks scenario names up here: no import back)
    from crowdrl.sim.config import SimConfig

CANDIDATES = 8
MAX_ROUNDS = 64
PLACE_CHUNK_ENVS = 256  # envs placed per pass (bounds temporary memory; same results)

# slot bases, one per call site (rounds and humans are added to them)
SLOT_ROBOT = 10_000
SLOT_ATTR = 20_000
SLOT_SPAWN = 30_000
SLOT_GOAL_CHANCE = 40_000
SLOT_GOAL = 50_000
SLOT_RESPAWN = 60_000
SLOT_NEIGHBOR = 70_000


def _native(rng: BatchRNG, t: torch.Tensor, dtype: torch.dtype) -> bool:
    """Whether this call goes to the native backend (``rng.backend``: CPU tensors and streams,
    float32/64; `crowdrl._native.NativeExtension.applies`)."""
    return scenario_native.EXT.applies(getattr(rng, "backend", None), t, rng.key, dtype=dtype)


def _first_valid(cands: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pick the first valid candidate along dim -2 (``cands [..., C, D]``, ``valid [..., C]``)."""
    ok = valid.any(-1)
    first = torch.argmax(valid.to(torch.int8), dim=-1)
    chosen = torch.gather(cands, -2, first[..., None, None].expand(*first.shape, 1,
                                                                   cands.shape[-1])).squeeze(-2)
    return chosen, ok


def sample_attributes(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, slot: int, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor]:
    """Radius and v_pref ``[b, N]``: U(0.3, 0.5), U(0.5, 1.5) when randomised, else constants."""
    n = cfg.num_humans
    if not cfg.randomize_attributes:
        full = torch.ones(idx.shape[0], n, dtype=dtype, device=idx.device)
        return full * cfg.human_radius, full * cfg.human_v_pref
    if _native(rng, idx, dtype):
        return scenario_native.sample_attributes(rng.key, rng.counter, idx, n, slot,
                                                 cfg.human_radius_range, cfg.human_v_pref_range,
                                                 dtype)
    u = rng.uniform(idx, (n, 2), slot, dtype)
    (r0, r1), (v0, v1) = cfg.human_radius_range, cfg.human_v_pref_range
    return r0 + (r1 - r0) * u[..., 0], v0 + (v1 - v0) * u[..., 1]


def _crossing_robot(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Robot start, goal ``[b, 2]`` and heading ``[b]`` of circle / square crossing.

    Holonomic: start and goal uniform in the arena square, at least ``robot_goal_min_dist`` apart,
    heading pi/2. Unicycle: start on the arena circle, goal in the square at least
    ``unicycle_goal_min_dist`` away, heading uniform.
    """
    if _native(rng, idx, dtype):
        uni = cfg.kinematics == "unicycle"
        return scenario_native.sample_robot(
            rng.key, rng.counter, idx, unicycle=uni, arena=cfg.arena_size,
            min_dist=cfg.unicycle_goal_min_dist if uni else cfg.robot_goal_min_dist,
            slot=SLOT_ROBOT, candidates=CANDIDATES, max_rounds=MAX_ROUNDS, dtype=dtype)
    return _sample_robot_torch(rng, idx, cfg, dtype)


def _sample_robot_torch(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`sample_robot` in torch ops (the CUDA path, and the reference of the native one)."""
    b, a = idx.shape[0], cfg.arena_size
    pos = torch.zeros(b, 2, dtype=dtype, device=idx.device)
    goal = torch.zeros_like(pos)
    done = torch.zeros(b, dtype=torch.bool, device=idx.device)
    uni = cfg.kinematics == "unicycle"
    min_d = cfg.unicycle_goal_min_dist if uni else cfg.robot_goal_min_dist
    for r in range(MAX_ROUNDS):
        u = rng.uniform(idx, (CANDIDATES, 4), SLOT_ROBOT + r, dtype)
        if uni:
            ang = u[..., 0] * 2 * math.pi
            start = torch.stack((a * torch.cos(ang), a * torch.sin(ang)), -1)
        else:
            start = (u[..., 0:2] * 2 - 1) * a
        g = (u[..., 2:4] * 2 - 1) * a
        valid = torch.linalg.vector_norm(start - g, dim=-1) >= min_d
        s_c, ok = _first_valid(torch.cat((start, g), -1), valid)
        take = ok & ~done
        pos = torch.where(take[:, None], s_c[:, :2], pos)
        goal = torch.where(take[:, None], s_c[:, 2:], goal)
        done = done | ok
        if bool(done.all()):
            break
    if uni:
        theta = rng.uniform(idx, (1,), SLOT_ROBOT - 1, dtype)[:, 0] * 2 * math.pi
    else:
        theta = torch.full((b,), math.pi / 2, dtype=dtype, device=idx.device)
    return pos, goal, theta


def _propose(
    u: torch.Tensor, cfg: SimConfig, v_pref: torch.Tensor, *, as_goal_for: torch.Tensor | None,
    noise: str, u_goal_y: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Proposals ``(point, goal)`` of shape ``[..., C, 2]`` from uniforms ``u [..., C, 4]``.

    For circle crossing the point is on the circle plus noise and the goal its mirror image. For
    square crossing the point lies in a random half and the goal in the other half, its y from
    ``u_goal_y [..., C]`` (a fifth draw, as the reference's five independent ones); with
    ``as_goal_for`` (current positions ``[..., 2]``) the point is a new goal on the side opposite
    to the current position.
    """
    vp = v_pref  # broadcastable to u[..., 0]
    if cfg.scenario == "circle_crossing":
        ang = u[..., 0] * 2 * math.pi
        if noise == "reference":
            nx, ny = u[..., 1] * 2.0, u[..., 2] * 2.0
        else:
            nx, ny = (u[..., 1] - 0.5) * vp, (u[..., 2] - 0.5) * vp
        R = cfg.circle_radius
        p = torch.stack((R * torch.cos(ang) + nx, R * torch.sin(ang) + ny), -1)
        return p, -p
    w = cfg.square_width
    if as_goal_for is not None:
        sign = -torch.sign(as_goal_for[..., 0])
        sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    else:
        sign = torch.where(u[..., 0] > 0.5, 1.0, -1.0).to(u.dtype)
    p = torch.stack((u[..., 1] * w * 0.5 * sign, (u[..., 2] - 0.5) * w), -1)
    gy = u[..., 0] if u_goal_y is None else u_goal_y  # goal mode: u0 draws no side
    g = torch.stack((u[..., 3] * w * 0.5 * -sign, (gy - 0.5) * w), -1)
    return p, g


def _sq_dist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Squared distances ``[..., I, J]`` of ``a [..., I, 2]`` and ``b [..., J, 2]``.

    ``|a|^2 + |b|^2 - 2 a.b`` with the dot product written out (a batched matmul of 2-vectors is
    slower than these few elementwise kernels).
    """
    bx, by = b[..., 0].unsqueeze(-2), b[..., 1].unsqueeze(-2)
    dot = a[..., 0:1] * bx + a[..., 1:2] * by
    return (a * a).sum(-1, keepdim=True) + (bx * bx + by * by) - 2.0 * dot


def _clearance_pairs(cfg: SimConfig, mode: str) -> tuple[tuple[int, int], ...]:
    """Which proposal point (0 = start, 1 = goal) keeps clear of which point of the others
    (0 = position, 1 = goal). CN++ circle crossing checks the new start against every agent's
    position and goal (the goal is its mirror); CrowdNav's square crossing checks the start
    against positions and the goal against goals; a goal change checks the new goal against
    positions and goals (circle) or goals (square)."""
    if mode == "goal":
        return ((1, 0), (1, 1)) if cfg.scenario == "circle_crossing" else ((1, 1),)
    return ((0, 0), (0, 1)) if cfg.scenario == "circle_crossing" else ((0, 0), (1, 1))


def place_humans(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, slot: int, todo: torch.Tensor,
    pos: torch.Tensor, goal: torch.Tensor, radius: torch.Tensor, v_pref: torch.Tensor,
    robot_pos: torch.Tensor, robot_goal: torch.Tensor, *, mode: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Place the humans ``todo [b, N]`` of envs ``idx`` with the reference's clearance check.

    ``mode="spawn"``: a new start (and its goal); ``mode="goal"``: a new goal only. A proposal
    keeps ``r_i + r_j + spawn_clearance`` from the robot and every other human, for the point
    pairs of :func:`_clearance_pairs`. The reference places humans one after the other; here all
    pending humans propose ``CANDIDATES`` points per round at once, and a human whose first valid
    proposal conflicts with a lower-indexed human placed in the same round retries in the next
    round: the same constraints hold after a few rounds instead of N sequential loops. Only the
    pending ``(env, human)`` pairs are drawn and tested (a respawn costs one human, not N).
    Returns the new ``(pos, goal)`` ``[b, N, 2]`` (unchanged where ``todo`` is False).
    Envs are independent, so large batches are placed ``PLACE_CHUNK_ENVS`` envs at a time (the
    ``[P, C, N]`` temporaries of 4096 fresh envs would take ~0.3 GB at once).
    On CPU the native backend places every env in one pass (same draws, same decisions).
    """
    if _native(rng, pos, pos.dtype):
        return scenario_native.place_humans(
            rng.key, rng.counter, idx, todo, pos, goal, radius, v_pref, robot_pos, robot_goal,
            slot=slot, circle=cfg.scenario == "circle_crossing", goal_mode=mode == "goal",
            centered=mode == "goal" or cfg.start_noise == "centered",
            unicycle=cfg.kinematics == "unicycle", circle_radius=cfg.circle_radius,
            square_width=cfg.square_width, robot_radius=cfg.robot_radius,
            spawn_clearance=cfg.effective_spawn_clearance, candidates=CANDIDATES,
            max_rounds=MAX_ROUNDS)
    return _place_humans_torch(rng, idx, cfg, slot, todo, pos, goal, radius, v_pref, robot_pos,
                               robot_goal, mode=mode)


def _place_humans_torch(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, slot: int, todo: torch.Tensor,
    pos: torch.Tensor, goal: torch.Tensor, radius: torch.Tensor, v_pref: torch.Tensor,
    robot_pos: torch.Tensor, robot_goal: torch.Tensor, *, mode: str,
) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`place_humans` in torch ops (the CUDA path, and the reference of the native one)."""
    b, n = todo.shape
    if b > PLACE_CHUNK_ENVS:
        parts = [_place_humans_torch(rng, idx[c], cfg, slot, todo[c], pos[c], goal[c], radius[c],
                              v_pref[c], robot_pos[c], robot_goal[c], mode=mode)
                 for c in (slice(s, s + PLACE_CHUNK_ENVS) for s in range(0, b, PLACE_CHUNK_ENVS))]
        return torch.cat([p for p, _ in parts]), torch.cat([g for _, g in parts])
    dev = pos.device
    pos, goal = pos.clone(), goal.clone()
    pending = todo.clone()
    humans = torch.arange(n, device=dev)
    lower = torch.ones(n, n, dtype=torch.bool, device=dev).tril(-1)  # j < i
    clearance = cfg.effective_spawn_clearance
    min_hh = radius.unsqueeze(-1) + radius.unsqueeze(-2) + clearance  # [b, N, N]
    min_hh2 = min_hh * min_hh
    min_hr = radius + cfg.robot_radius + clearance  # [b, N]
    robot_pts = (robot_pos, robot_goal)  # [b, 2] each
    pairs = _clearance_pairs(cfg, mode)
    noise = "centered" if mode == "goal" else cfg.start_noise
    elems = torch.arange(CANDIDATES * 4, device=dev)
    cand = torch.arange(CANDIDATES, device=dev)
    for r in range(MAX_ROUNDS):
        e, i = pending.nonzero(as_tuple=True)  # the P pending humans
        # draws [P, C, 4]: the elements (i, :, :) of env e's [N, C, 4] block of this round
        u = rng.uniform_at(idx[e], i[:, None] * elems.numel() + elems, slot + r,
                           pos.dtype).view(-1, CANDIDATES, 4)
        u_gy = None
        if cfg.scenario == "square_crossing" and mode != "goal":  # after the [N, C, 4] block
            u_gy = rng.uniform_at(idx[e], n * elems.numel() + i[:, None] * CANDIDATES + cand,
                                  slot + r, pos.dtype)
        here = pos[e, i].unsqueeze(-2)  # [P, 1, 2]
        p, g = _propose(u, cfg, v_pref[e, i].unsqueeze(-1),
                        as_goal_for=here if mode == "goal" else None, noise=noise,
                        u_goal_y=u_gy)
        if mode == "goal":  # the proposal is a new goal; the start stays
            p, g = here.expand_as(p), p
        mine = (p, g)  # [P, C, 2] each
        others = (pos[e], goal[e])  # [P, N, 2]
        obstacles = (~pending[e] & (humans != i[:, None])).unsqueeze(-2)  # [P, 1, N]: placed
        lim_hh = min_hh2[e, i].unsqueeze(-2)  # [P, 1, N]
        lim_hr = (min_hr[e, i] ** 2).unsqueeze(-1)  # [P, 1]
        any_placed = r > 0 or bool((~pending).any())  # a fresh spawn's first round: nobody
        bad = torch.zeros(p.shape[:-1], dtype=torch.bool, device=dev)  # [P, C]
        for a, c in pairs:
            dr = mine[a] - robot_pts[c][e].unsqueeze(-2)
            bad = bad | ((dr * dr).sum(-1) < lim_hr)
            if any_placed:
                bad = bad | ((_sq_dist(mine[a], others[c]) < lim_hh) & obstacles).any(-1)
        valid = ~bad
        if cfg.kinematics == "unicycle" and mode == "spawn":
            far = torch.linalg.vector_norm(p - robot_pos[e].unsqueeze(-2), dim=-1)
            valid = valid & (far >= cfg.circle_radius / 2)
        if r == MAX_ROUNDS - 1:  # the reference would loop forever: take the last proposal
            valid = valid | ~valid.any(-1, keepdim=True)
        chosen, ok = _first_valid(torch.cat((p, g), -1), valid)  # [P, 4], [P]
        # conflicts with lower-indexed humans of the same env chosen in this round (dense [b, N])
        ok_all = torch.zeros(b, n, dtype=torch.bool, device=dev)
        ok_all[e, i] = ok
        pts = torch.zeros(b, n, 4, dtype=pos.dtype, device=dev)
        pts[e, i] = chosen
        clash = torch.zeros(b, n, n, dtype=torch.bool, device=dev)
        for a, c in pairs:
            d = pts[..., 2 * a:2 * a + 2].unsqueeze(-2) - pts[..., 2 * c:2 * c + 2].unsqueeze(-3)
            clash = clash | ((d * d).sum(-1) < min_hh2)
        rejected = (clash & lower & ok_all.unsqueeze(-2)).any(-1)  # [b, N]
        accept = ok & ~rejected[e, i]
        ea, ia = e[accept], i[accept]
        pos[ea, ia] = chosen[accept, :2]
        goal[ea, ia] = chosen[accept, 2:]
        pending[ea, ia] = False
        if not bool(pending.any()):
            break
    return pos, goal


def _crossing_spawn(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, robot_pos: torch.Tensor,
    robot_goal: torch.Tensor, dtype: torch.dtype,
) -> dict[str, torch.Tensor]:
    """All humans of the envs ``idx``: fresh attributes and clear starts (see ``place_humans``)."""
    b, n = idx.shape[0], cfg.num_humans
    radius, v_pref = sample_attributes(rng, idx, cfg, SLOT_ATTR, dtype)
    zeros = torch.zeros(b, n, 2, dtype=dtype, device=idx.device)
    todo = torch.ones(b, n, dtype=torch.bool, device=idx.device)
    pos, goal = place_humans(rng, idx, cfg, SLOT_SPAWN, todo, zeros, zeros, radius, v_pref,
                             robot_pos, robot_goal, mode="spawn")
    return {"human_pos": pos, "human_goal": goal, "human_radius": radius,
            "human_v_pref": v_pref, "human_vel": torch.zeros_like(pos)}


def resample_humans(
    rng: BatchRNG, state: dict[str, torch.Tensor], which: torch.Tensor, cfg: SimConfig, *,
    mode: str,
) -> None:
    """In place: humans ``which [B, N]`` get a new goal (``mode="goal"``) or respawn.

    ``"goal"`` is the reference's ``update_human_goal`` (circle point with centred noise and the
    clearance check); ``"respawn"`` replaces the human by a fresh one (new attributes, new start on
    the circle, velocity 0), keeping its index, as CN++ does when a human reaches its goal.
    """
    native = _native(rng, state["human_pos"], state["human_pos"].dtype)
    if native and scenario_native.resample_humans(
            rng.key, rng.counter, which, state, respawn=mode == "respawn",
            randomize=cfg.randomize_attributes, attr_slot=SLOT_RESPAWN - 1,
            radius_range=cfg.human_radius_range, v_pref_range=cfg.human_v_pref_range,
            radius_const=cfg.human_radius, v_pref_const=cfg.human_v_pref,
            slot=SLOT_GOAL if mode == "goal" else SLOT_RESPAWN,
            circle=cfg.scenario == "circle_crossing",
            centered=mode == "goal" or cfg.start_noise == "centered",
            unicycle=cfg.kinematics == "unicycle", circle_radius=cfg.circle_radius,
            square_width=cfg.square_width, robot_radius=cfg.robot_radius,
            spawn_clearance=cfg.effective_spawn_clearance, candidates=CANDIDATES,
            max_rounds=MAX_ROUNDS):
        return  # one native call, in place (the same draws and decisions)
    env_idx = torch.nonzero(which.any(-1)).squeeze(-1)
    if env_idx.numel() == 0:
        return
    w = which[env_idx]
    sub = {k: state[k][env_idx] for k in ("human_pos", "human_goal", "human_vel",
                                          "human_radius", "human_v_pref")}
    if mode == "respawn":
        new_r, new_v = sample_attributes(rng, env_idx, cfg, SLOT_RESPAWN - 1,
                                         sub["human_pos"].dtype)
        sub["human_radius"] = torch.where(w, new_r, sub["human_radius"])
        sub["human_v_pref"] = torch.where(w, new_v, sub["human_v_pref"])
    pos, goal = place_humans(
        rng, env_idx, cfg, SLOT_GOAL if mode == "goal" else SLOT_RESPAWN, w, sub["human_pos"],
        sub["human_goal"], sub["human_radius"], sub["human_v_pref"], state["robot_pos"][env_idx],
        state["robot_goal"][env_idx], mode="goal" if mode == "goal" else "spawn")
    sub["human_pos"], sub["human_goal"] = pos, goal
    if mode == "respawn":
        sub["human_vel"] = torch.where(w[..., None], 0.0, sub["human_vel"])
    for k, v in sub.items():
        state[k][env_idx] = v


def _crossing_arrive(rng: BatchRNG, state: dict[str, torch.Tensor], which: torch.Tensor,
                     cfg: SimConfig) -> None:
    """Arrivals of circle / square crossing: respawn or a new goal (``cfg.arrival_mode``)."""
    resample_humans(rng, state, which, cfg,
                    mode="respawn" if cfg.arrival_mode == "respawn" else "goal")


def _crossing_extent(cfg: SimConfig) -> float:
    """Half-width of the area circle / square crossing use (for drawing)."""
    return max(cfg.arena_size, cfg.circle_radius if cfg.scenario == "circle_crossing"
               else cfg.square_width / 2)


def goal_change_draw(rng: BatchRNG, cfg: SimConfig, dtype: torch.dtype) -> torch.Tensor:
    """Which humans change goal this step (each independently with ``goal_change_chance``)."""
    u = rng.uniform(None, (cfg.num_humans,), SLOT_GOAL_CHANCE, dtype)
    return u < cfg.goal_change_chance


def neighbor_dist_draw(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, dtype: torch.dtype
) -> torch.Tensor:
    """ORCA neighbour distance per env: fixed, or U(5, 10) (the reference's shared side effect)."""
    if cfg.orca_neighbor_dist >= 0:
        return torch.full((idx.shape[0],), cfg.orca_neighbor_dist, dtype=dtype, device=idx.device)
    lo, hi = cfg.orca_neighbor_dist_range
    return lo + (hi - lo) * rng.uniform(idx, (1,), SLOT_NEIGHBOR, dtype)[:, 0]


# ---------------------------------------------------------------------------- the registry
RobotSampler = Callable[[BatchRNG, torch.Tensor, "SimConfig", torch.dtype],
                        tuple[torch.Tensor, torch.Tensor, torch.Tensor]]
HumanSpawner = Callable[[BatchRNG, torch.Tensor, "SimConfig", torch.Tensor, torch.Tensor,
                         torch.dtype], dict[str, torch.Tensor]]
ArrivalRule = Callable[[BatchRNG, dict[str, torch.Tensor], torch.Tensor, "SimConfig"], None]
ObstacleSampler = Callable[[BatchRNG, torch.Tensor, "SimConfig", torch.dtype],
                           tuple[torch.Tensor, torch.Tensor]]


@dataclass(frozen=True)
class Scenario:
    """One scenario: where the robot and the humans start and go.

    ``robot(rng, idx, cfg, dtype) -> (start [b, 2], goal [b, 2], heading [b])``;
    ``spawn(rng, idx, cfg, robot_pos, robot_goal, dtype) -> {"human_pos", "human_goal",
    "human_vel", "human_radius", "human_v_pref", *human_keys}`` (``[b, N, ...]``);
    ``human_keys``: the scenario's own per-human state keys (``[B, N]`` floats, e.g.
    ``human_start_time``; the env allocates them, checkpoints keep them);
    ``arrive(rng, state, which [B, N], cfg)`` changes in place the humans ``which`` that reached
    their goal; ``goal_changes``: whether CN++'s random goal changes (``random_goal_changing``)
    apply; ``extent(cfg)``: half-width of the square that holds the scene (drawing). Every draw
    must come from ``rng`` with slot numbers of the scenario's own, so test case ``k`` is the
    same scene in every run.

    ``obstacles(rng, idx, cfg, dtype) -> (obstacles [b, P, V, 2], obstacle_vertices [b, P])``
    (optional): the static obstacles of each env's episode (`crowdrl.sim.obstacles`: convex
    polygons counterclockwise, 2 vertices = a wall segment, 0 = padding), with ``P`` and ``V``
    fixed by the config (the env's state keeps its shape). It is drawn first; ``spawn`` is then
    called with the keyword ``layout=(obstacles, obstacle_vertices)`` of those envs, and the
    state holds the layout for ``arrive``. The env checks that the robot's start and goal and
    every human keep :func:`obstacle_clearance` from the obstacles (ValueError otherwise).
    """

    name: str
    robot: RobotSampler
    spawn: HumanSpawner
    arrive: ArrivalRule
    extent: Callable[[SimConfig], float]
    goal_changes: bool = True
    human_keys: tuple[str, ...] = ()
    obstacles: ObstacleSampler | None = None


SCENARIOS: dict[str, Scenario] = {}


def register_scenario(scenario: Scenario, *, replace: bool = False) -> Scenario:
    """Register ``scenario`` under ``scenario.name`` (ValueError if another holds the name)."""
    return add(SCENARIOS, scenario.name, scenario, kind="scenario", replace=replace)


def scenario_names() -> tuple[str, ...]:
    """The registered scenario names (the named built-ins register when `crowdrl.sim` loads)."""
    return tuple(SCENARIOS)


def get_scenario(name: str) -> Scenario:
    """The registered scenario ``name`` (ValueError naming the registered ones)."""
    return lookup(SCENARIOS, name, kind="scenario", adder="register_scenario")


def sample_robot(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Robot start, goal ``[b, 2]`` and heading ``[b]`` of the envs ``idx`` (``cfg.scenario``).

    A holonomic robot's heading is pi/2 in every scenario, as in the reference's crossings: its
    motion never uses it, but the observation does (``robot_node``'s theta), so a policy
    trained in one scenario reads the value it was trained with in every other. A unicycle
    robot keeps the scenario's heading."""
    start, goal, heading = get_scenario(cfg.scenario).robot(rng, idx, cfg, dtype)
    if cfg.kinematics == "holonomic":
        heading = torch.full_like(heading, math.pi / 2)
    return start, goal, heading


def sample_obstacles(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The static obstacles ``([b, P, V, 2], [b, P])`` of the envs ``idx`` (``cfg.scenario``),
    None for a scenario without obstacles."""
    hook = get_scenario(cfg.scenario).obstacles
    return None if hook is None else hook(rng, idx, cfg, dtype)


def obstacle_clearance(cfg: SimConfig) -> float:
    """The margin (m) every placed disc keeps from the obstacles beyond its radius: the spawn
    clearance of the human-human and human-robot checks (``effective_spawn_clearance``)."""
    return cfg.effective_spawn_clearance


def check_clear(cfg: SimConfig, layout: tuple[torch.Tensor, torch.Tensor], field: str,
                centers: torch.Tensor, radii: torch.Tensor | float,
                case_ids: torch.Tensor) -> None:
    """Raise a one-line ValueError naming ``field`` and the first case where a disc
    (``centers [b, M, 2]``, ``radii``) does not keep :func:`obstacle_clearance` from the
    obstacles ``layout`` of its env (one host sync; at resets only)."""
    from crowdrl.sim.obstacles import circles_clear

    ok = circles_clear(centers, radii, *layout, margin=obstacle_clearance(cfg))
    if bool(ok.all()):
        return
    env, k = (int(i) for i in (~ok).nonzero()[0])
    where = [round(float(x), 3) for x in centers[env, k]]
    what = field if centers.shape[1] == 1 else f"{field}[{k}]"
    raise ValueError(
        f"scenario {cfg.scenario!r}, case {int(case_ids[env])}: {what} at {where} is not clear "
        f"of the obstacles (radius + {obstacle_clearance(cfg):g} m spawn clearance; "
        f"num_humans={cfg.num_humans})")


def spawn_humans(
    rng: BatchRNG, idx: torch.Tensor, cfg: SimConfig, robot_pos: torch.Tensor,
    robot_goal: torch.Tensor, dtype: torch.dtype,
    layout: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> dict[str, torch.Tensor]:
    """All humans of the envs ``idx`` (``cfg.scenario``): attributes, starts, goals (clear of
    the obstacles ``layout`` of those envs, for a scenario that has them)."""
    spawn = get_scenario(cfg.scenario).spawn
    if layout is None:
        return spawn(rng, idx, cfg, robot_pos, robot_goal, dtype)
    return spawn(rng, idx, cfg, robot_pos, robot_goal, dtype, layout=layout)


def arrive_humans(rng: BatchRNG, state: dict[str, torch.Tensor], which: torch.Tensor,
                  cfg: SimConfig) -> None:
    """In place: what ``cfg.scenario`` does with the humans ``which [B, N]`` at their goal."""
    get_scenario(cfg.scenario).arrive(rng, state, which, cfg)


for _name in ("circle_crossing", "square_crossing"):
    register_scenario(Scenario(_name, _crossing_robot, _crossing_spawn, _crossing_arrive,
                               _crossing_extent))
