"""The reference's isotropic social force model (CrowdNav++ ``social_force.py``), batched, with
the wall term of Helbing & Molnar (1995) / Helbing, Farkas & Vicsek (2000) for static obstacles.
"""

from __future__ import annotations

import torch

from crowdrl.sim.geometry import clip_norm

WALL_A = 25.0
"""Wall repulsion strength, m/s^2: Helbing, Farkas & Vicsek (2000)'s ``A_i = 2 x 10^3 N`` for an
``m_i = 80 kg`` pedestrian (the model here works in accelerations, as the agent term does)."""
WALL_B = 0.08
"""Wall repulsion range, m: Helbing, Farkas & Vicsek (2000)'s ``B_i``."""


def wall_force(pos: torch.Tensor, radius: torch.Tensor, obstacles: torch.Tensor,
               obstacle_vertices: torch.Tensor, *, A: float = WALL_A,
               B: float = WALL_B) -> torch.Tensor:
    """``sum_W A exp((r_i - d_iW) / B) n_iW`` ``[..., N, 2]``: the wall term of Helbing et al.
    (2000), against the nearest point of each obstacle polygon (``d_iW`` the distance from the
    centre, negative inside; ``n_iW`` the outward unit normal; `crowdrl.sim.obstacles`)."""
    from crowdrl.sim.obstacles import wall_normals

    normal, dist = wall_normals(pos, obstacles, obstacle_vertices)
    w = A * torch.exp((radius.unsqueeze(-1) - dist) / B)
    return (w.unsqueeze(-1) * normal).sum(-2)


def _native_ok(backend: str | None, *tensors: torch.Tensor) -> bool:
    """Whether the native kernel runs this call (`crowdrl._native.NativeExtension.applies`);
    ``"auto"`` also needs one dtype and shape across the inputs."""
    from crowdrl.sim.social_force_native import EXT

    pos = tensors[0]
    if not EXT.applies(backend, *tensors):
        return False
    uniform = (all(t.dtype == pos.dtype and t.shape[:-1] == pos.shape[:-1] for t in tensors[1:3])
               and all(t.dtype == pos.dtype and t.shape == pos.shape[:-1] for t in tensors[3:]))
    return uniform or backend == "native"  # "native" lets the kernel name the mismatch


def social_force_velocities(
    pos: torch.Tensor,
    vel: torch.Tensor,
    goal: torch.Tensor,
    radius: torch.Tensor,
    v_pref: torch.Tensor,
    *,
    A: float = 2.0,
    B: float = 1.0,
    KI: float = 1.0,
    dt: float = 0.25,
    mask: torch.Tensor | None = None,
    active: torch.Tensor | None = None,
    obstacles: torch.Tensor | None = None,
    obstacle_vertices: torch.Tensor | None = None,
    wall_A: float = WALL_A,
    wall_B: float = WALL_B,
    backend: str | None = None,
) -> torch.Tensor:
    """New velocities ``[..., N, 2]`` of agents driven by the social force.

    ``v' = v + dt * (KI (v_des - v) + sum_j A exp((r_i + r_j - d_ij) / B) e_ji)``, clipped to
    ``v_pref``; ``v_des`` is the unit vector to the goal times ``v_pref``. ``mask`` marks real
    agents (others neither feel nor exert forces and get zero velocity); ``active`` marks the
    agents whose velocity is computed (others, e.g. a visible robot, only exert forces and keep
    their velocity). With ``obstacles [..., P, V, 2]`` / ``obstacle_vertices [..., P]`` (or one
    unbatched layout; `crowdrl.sim.obstacles`) the force gains :func:`wall_force` (``wall_A``,
    ``wall_B``). ``backend``: "auto" (the C++ kernel of
    :mod:`crowdrl.sim.social_force_native` for CPU float tensors when it builds, else torch),
    "torch", "native", or None (default): the process default (``"torch"`` with
    ``CROWDRL_SF_NATIVE=0``, else ``"auto"``).
    """
    if _native_ok(backend, pos, vel, goal, radius, v_pref):
        from crowdrl.sim.social_force_native import social_force_velocities_native

        return social_force_velocities_native(pos, vel, goal, radius, v_pref, A=A, B=B, KI=KI,
                                              dt=dt, mask=mask, active=active,
                                              obstacles=obstacles,
                                              obstacle_vertices=obstacle_vertices,
                                              wall_A=wall_A, wall_B=wall_B)
    to_goal = goal - pos
    dist_goal = torch.linalg.vector_norm(to_goal, dim=-1, keepdim=True)
    v_des = to_goal / dist_goal.clamp_min(1e-12) * v_pref.unsqueeze(-1)
    f_goal = KI * (v_des - vel)

    # pairwise terms on x / y components ([..., i, j]) to keep the hot loop to a few kernels
    px, py = pos[..., 0], pos[..., 1]
    dx = px.unsqueeze(-1) - px.unsqueeze(-2)  # p_i - p_j
    dy = py.unsqueeze(-1) - py.unsqueeze(-2)
    d = torch.sqrt(dx * dx + dy * dy)
    n = pos.shape[-2]
    pair = ~torch.eye(n, dtype=torch.bool, device=pos.device)
    if mask is not None:
        pair = pair & mask.unsqueeze(-1) & mask.unsqueeze(-2)
    # A exp((r_i + r_j - d) / B) along the unit vector from j to i, zero for non-pairs
    w = torch.exp((radius.unsqueeze(-1) + radius.unsqueeze(-2) - d) / B)
    w = w * (A * pair.to(d.dtype) / d.clamp_min(1e-12))
    f_rep = torch.stack(((w * dx).sum(-1), (w * dy).sum(-1)), -1)
    if obstacles is not None:
        f_rep = f_rep + wall_force(pos, radius, obstacles, obstacle_vertices, A=wall_A, B=wall_B)

    new_vel = clip_norm(vel + (f_goal + f_rep) * dt, v_pref)
    if active is not None:
        new_vel = torch.where(active.unsqueeze(-1), new_vel, vel)
    if mask is not None:
        new_vel = torch.where(mask.unsqueeze(-1), new_vel, torch.zeros_like(new_vel))
    return new_vel
