"""A batched 2-D lidar and line-of-sight against static obstacles (and human discs), pure torch.

Layouts are `crowdrl.sim.obstacles`'s ``obstacles [..., P, V, 2]`` / ``obstacle_vertices
[..., P]`` (or one unbatched layout for all); everything broadcasts over the leading dimensions
and stays on the inputs' device and dtype. :func:`lidar_scan` and :func:`line_of_sight` have a
native CPU twin (:mod:`crowdrl.sim.lidar_native`, the ``backend`` keyword as everywhere in
crowdrl).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from crowdrl.sim.obstacles import _inside, edges, segment_intersection

__all__ = ["line_of_sight", "lidar_scan", "ray_angles"]


def ray_angles(num_rays: int, fov: float = 2.0 * math.pi, *, dtype: torch.dtype = torch.float32,
               device: torch.device | str | None = None) -> Tensor:
    """Ray directions relative to the heading, ``[num_rays]`` radians: ``k 2 pi / R`` around a
    full circle, else evenly from ``-fov / 2`` to ``fov / 2`` (both ends included)."""
    k = torch.arange(num_rays, dtype=dtype, device=device)
    if fov >= 2.0 * math.pi - 1e-9:
        return k * (2.0 * math.pi / num_rays)
    if num_rays == 1:
        return k * 0.0
    return -fov / 2.0 + k * (fov / (num_rays - 1))


def _ray_disc(origin: Tensor, u: Tensor, centers: Tensor, radii: Tensor) -> Tensor:
    """Distance along unit rays ``u [..., R, 2]`` from ``origin [..., 2]`` to the first point of
    each disc, ``[..., R, N]`` (``inf`` if missed; 0 if the origin is inside)."""
    w = centers.unsqueeze(-3) - origin.unsqueeze(-2).unsqueeze(-2)  # [..., 1, N, 2]
    b = (w * u.unsqueeze(-2)).sum(-1)  # [..., R, N]
    c = (w * w).sum(-1) - radii.unsqueeze(-2) ** 2
    disc = b * b - c
    t = b - disc.clamp_min(0.0).sqrt()
    inf = torch.full_like(t, float("inf"))
    hit = torch.where((disc >= 0) & (t >= 0), t, inf)
    return torch.where(c <= 0, torch.zeros_like(t), hit)


def lidar_scan(
    origin: Tensor,
    obstacles: Tensor | None,
    obstacle_vertices: Tensor | None,
    *,
    num_rays: int,
    max_range: float,
    heading: Tensor | None = None,
    fov: float = 2.0 * math.pi,
    human_pos: Tensor | None = None,
    human_radius: Tensor | None = None,
    human_mask: Tensor | None = None,
    backend: str | None = None,
) -> Tensor:
    """Ranges ``[..., num_rays]`` of a 2-D lidar at ``origin [..., 2]``.

    Rays at ``heading [...]`` (radians; None: 0, world frame) plus `ray_angles` return the
    distance to the first obstacle edge they hit (0 when the origin is inside a polygon) and,
    with ``human_pos [..., N, 2]`` / ``human_radius [..., N]`` (``human_mask`` marks the real
    ones), to the first human disc; ``max_range`` where nothing is hit within it.
    ``backend``: "auto" (the C++ kernel for CPU float tensors when it builds), "torch",
    "native", or None: the process default (``"torch"`` with ``CROWDRL_LIDAR_NATIVE=0``).
    """
    dtype, dev = origin.dtype, origin.device
    ang = ray_angles(num_rays, fov, dtype=dtype, device=dev)
    if heading is not None:
        ang = heading.to(dtype).unsqueeze(-1) + ang
    u = torch.stack((torch.cos(ang), torch.sin(ang)), -1)  # [(...), R, 2]
    u = u.expand(*origin.shape[:-1], num_rays, 2)
    from crowdrl.sim import lidar_native  # lazy: builds the extension on first use

    tensors = [t for t in (origin, obstacles, human_pos, human_radius) if t is not None]
    if lidar_native.EXT.applies(backend, *tensors, dtype=dtype):
        return lidar_native.lidar_scan_native(origin, u, obstacles, obstacle_vertices, human_pos,
                                              human_radius, human_mask, max_range)
    best = torch.full(u.shape[:-1], float(max_range), dtype=dtype, device=dev)
    if obstacles is not None:
        a, b, valid = edges(obstacles.to(dtype), obstacle_vertices)
        o = origin.unsqueeze(-2)  # [..., 1, 2]
        p0 = o.unsqueeze(-2).unsqueeze(-2)  # [..., 1, 1, 1, 2]
        p1 = (o + max_range * u).unsqueeze(-2).unsqueeze(-2)  # [..., R, 1, 1, 2]
        hit, t = segment_intersection(p0, p1, a.unsqueeze(-4), b.unsqueeze(-4))
        t = torch.where(hit & valid.unsqueeze(-3), t, torch.full_like(t, float("inf")))
        if t.shape[-1] * t.shape[-2]:
            dist = (t * max_range).amin(-1)  # [..., R, P]
            inside = _inside(o, a, b, valid, obstacle_vertices.to(dev))  # [..., 1, P]
            dist = torch.where(inside, torch.zeros_like(dist), dist)
            best = torch.minimum(best, dist.amin(-1))
    if human_pos is not None:
        d = _ray_disc(origin, u, human_pos.to(dtype), human_radius.to(dtype))
        if human_mask is not None:
            d = d.masked_fill(~human_mask.unsqueeze(-2), float("inf"))
        if d.shape[-1]:
            best = torch.minimum(best, d.amin(-1))
    return best


def line_of_sight(origin: Tensor, targets: Tensor, obstacles: Tensor,
                  obstacle_vertices: Tensor, *, backend: str | None = None) -> Tensor:
    """Whether the segment from ``origin [..., 2]`` to each target ``[..., N, 2]`` crosses no
    obstacle edge: ``[..., N]`` bool (centre to centre: a target behind an obstacle is hidden,
    one inside a polygon too). ``backend`` as :func:`lidar_scan`'s (the same C++ extension)."""
    from crowdrl.sim import lidar_native

    if lidar_native.EXT.applies(backend, origin, targets, obstacles, dtype=origin.dtype):
        return lidar_native.line_of_sight_native(origin, targets, obstacles, obstacle_vertices)
    a, b, valid = edges(obstacles.to(origin.dtype), obstacle_vertices)
    p0 = origin.unsqueeze(-2).unsqueeze(-2).unsqueeze(-2)  # [..., 1, 1, 1, 2]
    p1 = targets.unsqueeze(-2).unsqueeze(-2)  # [..., N, 1, 1, 2]
    hit, _ = segment_intersection(p0, p1, a.unsqueeze(-4), b.unsqueeze(-4))
    return ~(hit & valid.unsqueeze(-3)).flatten(-2).any(-1)
