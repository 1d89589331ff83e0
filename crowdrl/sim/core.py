"""Simulator physics: the state, human velocities, the robot's motion, termination.

The state is a dict of batch-first tensors (see ``docs/design.md``). Everything here is a pure
function of it except :func:`step_humans_events` (goal changes and respawns, drawn from the
per-env RNG). The environment (``crowdrl.envs.crowdnav``) orders these calls as the reference does.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypedDict

import torch
from torch import Tensor

from crowdrl.sim.config import SimConfig
from crowdrl.sim.geometry import (
    clip_norm,
    surface_distance,
    unicycle_command,
    unicycle_move,
)
from crowdrl.sim.humans import get_human_model
from crowdrl.sim.outcome import Outcome
from crowdrl.sim.rng import BatchRNG
from crowdrl.sim.scenario import arrive_humans, get_scenario, goal_change_draw, resample_humans

if TYPE_CHECKING:
    from crowdrl.sim.orca_obstacles import RVOObstacles


class SimState(TypedDict):
    """The simulator state: batch-first tensors, ``B`` envs, ``N`` humans (docs/design.md's
    table; `tests/test_sim.py` checks them against it). A plain typed dict: a tensorclass costs
    ~2.6 us per field read and ~8.8 us per write against ~0.1 us here (measured, tensordict
    0.15), about 1 ms of a 13 ms env step at B = 128."""

    robot_pos: Tensor  # [B, 2] m, world frame
    robot_vel: Tensor  # [B, 2] m/s
    robot_goal: Tensor  # [B, 2]
    robot_theta: Tensor  # [B] heading (rad)
    robot_v: Tensor  # [B] unicycle speed (m/s)
    human_pos: Tensor  # [B, N, 2]
    human_vel: Tensor  # [B, N, 2]
    human_goal: Tensor  # [B, N, 2]
    human_radius: Tensor  # [B, N]
    human_v_pref: Tensor  # [B, N]
    neighbor_dist: Tensor  # [B] ORCA neighbour distance
    time: Tensor  # [B] simulated seconds since reset
    step_count: Tensor  # [B] int64 steps since reset


class EnvState(SimState, total=False):
    """`SimState` plus what `crowdrl.envs.CrowdNavEnv` keeps between steps (M history steps,
    K predicted steps)."""

    potential: Tensor  # [B] D_prev of r_pot
    pos_hist: Tensor  # [B, M, N, 2] observed human positions, oldest first
    vis_hist: Tensor  # [B, M, N] bool, which of them were visible
    seen_vel: Tensor  # [B, N, 2] last observed velocities (const_vel predictors)
    pred_pos: Tensor  # [B, N, K, 2] the last predictions (methods with a predictor)
    pred_mask: Tensor  # [B, N] bool
    human_start_time: Tensor  # [B, N] a scenario's key (delayed circular crossing): wait until
    obstacles: Tensor  # [B, P, V, 2] static obstacles (scenarios with an obstacle hook)
    obstacle_vertices: Tensor  # [B, P] int64 vertex counts (0 padding, 2 a wall segment)
    orca_obstacles: RVOObstacles  # the layouts processed for ORCA (derived, redone at resets)


State = SimState
STATE_KEYS = tuple(SimState.__annotations__)
OBSTACLE_KEYS = ("obstacles", "obstacle_vertices", "orca_obstacles")
"""The state keys of a scene with static obstacles (absent without): the layout and its
processed form for ORCA (`crowdrl.sim.orca_obstacles.process_obstacles`, recomputed where the
layout changes, i.e. for the envs that reset; not checkpointed, see `CrowdNavEnv.get_state`)."""


def human_velocities(state: State, cfg: SimConfig) -> torch.Tensor:
    """New human velocities ``[B, N, 2]`` from the current state: the config's human model
    (`crowdrl.sim.humans`).

    A scenario with waiting humans (a ``human_start_time [B, N]`` state key, e.g. delayed
    circular crossing) holds each of them still until ``time`` reaches its start time: the model
    sees it as an agent standing at its goal, and its velocity is 0. Without the key (every
    other scenario) this is the model alone.
    """
    model = get_human_model(cfg.human_model)
    start = state.get("human_start_time")
    if start is None:
        return model(state, cfg)
    waiting = (state["time"][:, None] < start)[..., None]
    held = dict(state, human_goal=torch.where(waiting, state["human_pos"], state["human_goal"]))
    return torch.where(waiting, torch.zeros_like(state["human_vel"]), model(held, cfg))


def human_future(state: State, cfg: SimConfig, steps: int) -> torch.Tensor:
    """Side-effect-free rollout of the human model: positions ``[B, N, steps, 2]`` at t+1..t+K.

    No goal changes or respawns happen inside the horizon. A visible robot is extrapolated at
    its current velocity (reference ``truth`` prediction).
    """
    s = {k: state[k] for k in ("human_pos", "human_vel", "human_goal", "human_radius",
                               "human_v_pref", "neighbor_dist", "robot_pos", "robot_vel",
                               "robot_goal", *OBSTACLE_KEYS) if k in state}
    if "human_start_time" in state:  # waiting humans start inside the horizon on time
        s["human_start_time"], s["time"] = state["human_start_time"], state["time"]
    out = []
    for _ in range(steps):
        v = human_velocities(s, cfg)
        s["human_vel"] = v
        s["human_pos"] = s["human_pos"] + v * cfg.dt
        s["robot_pos"] = s["robot_pos"] + s["robot_vel"] * cfg.dt
        if "time" in s:
            s["time"] = s["time"] + cfg.dt
        out.append(s["human_pos"])
    return torch.stack(out, dim=2)


def robot_command(
    state: State, action: torch.Tensor, cfg: SimConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Clip the raw action: returns ``(velocity [B,2], v [B], dtheta [B])``.

    Holonomic: ``(vx, vy)`` rescaled to norm <= v_pref; ``v`` is its norm and ``dtheta`` 0.
    Unicycle: the reference's increments (``dv``, ``dtheta`` clipped, ``v`` accumulated).
    """
    if cfg.kinematics == "holonomic":
        vel = clip_norm(action, cfg.robot_v_pref)
        return vel, torch.linalg.vector_norm(vel, dim=-1), torch.zeros_like(vel[:, 0])
    v, dtheta = unicycle_command(action, state["robot_v"], v_pref=cfg.robot_v_pref,
                                 dv_range=cfg.unicycle_dv_range,
                                 dtheta_max=cfg.unicycle_dtheta_max)
    theta = state["robot_theta"] + dtheta
    vel = torch.stack((v * torch.cos(theta), v * torch.sin(theta)), -1)
    return vel, v, dtheta


def move(
    state: State, robot_vel: torch.Tensor, robot_v: torch.Tensor, dtheta: torch.Tensor,
    human_vel: torch.Tensor, cfg: SimConfig,
) -> State:
    """Advance robot and humans by one ``dt``; returns a new state dict."""
    new = dict(state)
    if cfg.kinematics == "holonomic":
        new["robot_pos"] = state["robot_pos"] + robot_vel * cfg.dt
        new["robot_theta"] = state["robot_theta"]
    else:
        new["robot_pos"], new["robot_theta"] = unicycle_move(
            state["robot_pos"], state["robot_theta"], robot_v, dtheta, cfg.dt)
    new["robot_vel"] = robot_vel
    new["robot_v"] = robot_v
    new["human_vel"] = human_vel
    new["human_pos"] = state["human_pos"] + human_vel * cfg.dt
    new["time"] = state["time"] + cfg.dt
    new["step_count"] = state["step_count"] + 1
    return new


def obstacle_distance(state: State, cfg: SimConfig) -> Tensor | None:
    """The robot's surface distance to the nearest static obstacle ``[B]`` (m; the distance of
    its centre minus ``robot_radius``, so ``< 0`` is a touch), None in a scene without
    obstacles (``inf`` in an env whose layout is empty)."""
    if "obstacles" not in state:
        return None
    from crowdrl.sim.obstacles import point_distance

    d = point_distance(state["robot_pos"].unsqueeze(-2), state["obstacles"],
                       state["obstacle_vertices"])
    return d.squeeze(-1) - cfg.robot_radius


def assess(state: State, cfg: SimConfig, d_obst: Tensor | None = None,
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Termination on a state: ``(outcome [B] int64, d_min [B], goal_dist [B])``.

    Precedence timeout > collision (a human) > collision with an obstacle (``d_obst < 0``,
    `obstacle_distance`, given in a scene with obstacles) > goal (reference ``calc_reward``).
    ``d_min`` is the smallest surface distance to any human with the actual (randomised) radii.
    """
    d = surface_distance(state["robot_pos"], cfg.robot_radius, state["human_pos"],
                         state["human_radius"])
    d_min = d.min(-1).values
    goal_dist = torch.linalg.vector_norm(state["robot_pos"] - state["robot_goal"], dim=-1)
    limit = cfg.time_limit - (1.0 if cfg.timeout == "reference" else 0.0)
    outcome = torch.full_like(goal_dist, int(Outcome.NOTHING), dtype=torch.int64)
    outcome = torch.where(goal_dist < cfg.effective_goal_radius, int(Outcome.GOAL), outcome)
    if d_obst is not None:
        outcome = torch.where(d_obst < 0, int(Outcome.COLLISION_OBSTACLE), outcome)
    outcome = torch.where(d_min < 0, int(Outcome.COLLISION), outcome)
    outcome = torch.where(state["time"] >= limit - 1e-6, int(Outcome.TIMEOUT), outcome)
    return outcome, d_min, goal_dist


def step_humans_events(state: State, rng: BatchRNG, cfg: SimConfig) -> torch.Tensor:
    """In place, after the move: random goal changes every 5 s (scenarios that have them), then
    arrivals (``‖goal - pos‖ < radius``), handled as the scenario says (respawn, new goal...).
    Returns the arrivals ``[B, N]`` (bool; the human-side metrics of ``crowdrl.evaluate``)."""
    if cfg.random_goal_changing and cfg.goal_change_chance > 0 and get_scenario(
            cfg.scenario).goal_changes:
        due = (state["step_count"] % cfg.goal_change_every) == 0
        change = goal_change_draw(rng, cfg, state["human_pos"].dtype) & due[:, None]
        resample_humans(rng, state, change, cfg, mode="goal")
    arrived = torch.linalg.vector_norm(state["human_goal"] - state["human_pos"],
                                       dim=-1) < state["human_radius"]
    arrive_humans(rng, state, arrived, cfg)
    return arrived


def check_finite(state: State) -> None:
    """Raise ``FloatingPointError`` naming the fields and envs where the state is not finite.

    One fused reduction and one host sync per step; the per-field report only on failure.
    """
    keys = ("robot_pos", "robot_vel", "human_pos", "human_vel")
    total = sum(state[k].sum() for k in keys)
    if bool(torch.isfinite(total)):
        return
    bad = []
    for k in keys:
        v = state[k]
        nf = ~torch.isfinite(v).reshape(v.shape[0], -1).all(-1)
        if bool(nf.any()):
            bad.append(f"{k} (envs {torch.nonzero(nf).squeeze(-1).tolist()[:8]})")
    raise FloatingPointError("non-finite simulator state in " + ", ".join(bad))
