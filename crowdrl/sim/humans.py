"""Human models by name: `HUMAN_MODELS`, filled by `register_human_model`.

A human model is ``fn(state, cfg) -> [B, N, 2]``: the humans' new velocities from the simulator
state (`crowdrl.sim.core.STATE_KEYS`, batch-first) and its `SimConfig`. It is a pure function
(no RNG, no writes to ``state``): the simulator calls it for the step and again, side-effect
free, to roll out the true future (``truth`` predictions, intrusion checks). With
``cfg.robot_visible`` the robot is one more agent to avoid (`agents_with_robot`).

To add a human model: in a file of your own,

    @register_human_model("stopped")
    def stopped(state, cfg):
        return torch.zeros_like(state["human_vel"])

then ``humans.model=stopped plugins=[my_module]`` on the command line (`RunSpec(humans=...)`
in a script). examples/custom_human_model.py
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import torch

from crowdrl.registry import add, lookup
from crowdrl.sim.geometry import preferred_velocity
from crowdrl.sim.orca import orca_velocities
from crowdrl.sim.social_force import social_force_velocities

if TYPE_CHECKING:
    from crowdrl.sim.config import SimConfig

State = dict[str, torch.Tensor]
HumanModel = Callable[[State, "SimConfig"], torch.Tensor]

HUMAN_MODELS: dict[str, HumanModel] = {}


def register_human_model(name: str, *, replace: bool = False) -> Callable[[HumanModel],
                                                                           HumanModel]:
    """Decorator: register ``fn(state, cfg) -> [B, N, 2]`` as human model ``name``."""

    def register(fn: HumanModel) -> HumanModel:
        return add(HUMAN_MODELS, name, fn, kind="human model", replace=replace)

    return register


def get_human_model(name: str) -> HumanModel:
    """The registered human model ``name`` (ValueError naming the registered ones)."""
    return lookup(HUMAN_MODELS, name, kind="human model", adder="register_human_model")


def agents_with_robot(state: State, cfg: SimConfig) -> tuple[torch.Tensor, ...]:
    """Agents as the human model sees them: ``(pos, vel, radius)`` of the humans, plus the
    robot last when it is visible."""
    pos, vel, r = state["human_pos"], state["human_vel"], state["human_radius"]
    if not cfg.robot_visible:
        return pos, vel, r
    rr = torch.full_like(r[:, :1], cfg.robot_radius)
    return (torch.cat((pos, state["robot_pos"][:, None]), 1),
            torch.cat((vel, state["robot_vel"][:, None]), 1), torch.cat((r, rr), 1))


@register_human_model("orca")
def orca(state: State, cfg: SimConfig) -> torch.Tensor:
    """ORCA (RVO2) towards each human's goal at its preferred speed, with RVO2's static
    obstacles where the state has them."""
    n = cfg.num_humans
    pos, vel, radius = agents_with_robot(state, cfg)
    pref = preferred_velocity(state["human_pos"], state["human_goal"])
    max_speed = state["human_v_pref"]
    if cfg.robot_visible:
        pref = torch.cat((pref, state["robot_vel"][:, None]), 1)
        max_speed = torch.cat((max_speed, torch.full_like(max_speed[:, :1], cfg.robot_v_pref)), 1)
    max_nb = cfg.orca_max_neighbors if cfg.orca_max_neighbors >= 0 else pos.shape[1] - 1
    new = orca_velocities(
        pos, vel, pref, radius + 0.01 + cfg.orca_safety_space, max_speed,
        neighbor_dist=state["neighbor_dist"], max_neighbors=max_nb,
        time_horizon=cfg.orca_time_horizon, dt=cfg.dt, **orca_obstacle_args(state))
    return new[:, :n]


def orca_obstacle_args(state: State) -> dict[str, object]:
    """The static obstacles of ``state`` as `orca_velocities` keywords: the processed layouts
    (``orca_obstacles``, made at the resets) where the state has them, else the raw layout
    (processed on the call), nothing in a scene without obstacles (RVO2's ``timeHorizonObst``
    is the agents' time horizon, 5 s, as CrowdNav sets it)."""
    if "orca_obstacles" in state:
        return {"obstacles": state["orca_obstacles"]}
    if "obstacles" in state:
        return {"obstacles": state["obstacles"], "obstacle_vertices": state["obstacle_vertices"]}
    return {}


@register_human_model("sf")
def social_force(state: State, cfg: SimConfig) -> torch.Tensor:
    """Social force (the reference's A, B, KI); a visible robot repels but is not driven; the
    wall term of the static obstacles where the state has them."""
    n = cfg.num_humans
    pos, vel, radius = agents_with_robot(state, cfg)
    goal, v_pref = state["human_goal"], state["human_v_pref"]
    active = None
    if cfg.robot_visible:
        goal = torch.cat((goal, state["robot_goal"][:, None]), 1)
        v_pref = torch.cat((v_pref, torch.full_like(v_pref[:, :1], cfg.robot_v_pref)), 1)
        active = torch.ones(pos.shape[:2], dtype=torch.bool, device=pos.device)
        active[:, n:] = False
    new = social_force_velocities(pos, vel, goal, radius, v_pref, A=cfg.sf_A, B=cfg.sf_B,
                                  KI=cfg.sf_KI, dt=cfg.dt, active=active,
                                  obstacles=state.get("obstacles"),
                                  obstacle_vertices=state.get("obstacle_vertices"))
    return new[:, :n]
