"""Native CPU backend of :func:`crowdrl.sim.lidar.lidar_scan`, :func:`crowdrl.sim.lidar.
line_of_sight` and :func:`crowdrl.sim.obstacles.point_distance` (C++ extension).

``csrc/lidar.cpp`` casts the torch function's rays (their directions are computed in torch, so
both backends use the same ones) one at a time against every obstacle edge and human disc of its
batch element, with the torch function's expressions, parallel over batch elements with
``at::parallel_for``; it agrees with the torch function to rounding. The same edge tests serve
the line of sight (robot to each human) and the projections the distance to the nearest
obstacle: one pass per env instead of ``[B, N, P, V]`` temporaries (the per-step costs of a
scene with obstacles). Built on first use (see :mod:`crowdrl._native`);
``CROWDRL_LIDAR_NATIVE=0`` disables it.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from crowdrl._native import NativeExtension, ops_namespace

__all__ = ["EXT", "lidar_scan_native", "line_of_sight_native", "native_available",
           "native_error", "point_distance_native"]

EXT = NativeExtension(
    "lidar", [Path(__file__).resolve().parent / "csrc" / "lidar.cpp"],
    ops_namespace("crowdrl_lidar", "lidar_scan", "line_of_sight", "point_distance"),
    extra_cflags=["-O3", "-fopenmp", "-ffp-contract=off", "-fno-math-errno"],
    extra_ldflags=["-fopenmp"],
    what="native lidar backend")

native_error: str | None
"""Why the native backend is unavailable (None while it is, or before the first attempt)."""
__getattr__ = EXT.module_getattr(__name__)
native_available = EXT.available  # builds on the first call; never raises


def lidar_scan_native(origin: Tensor, dirs: Tensor, obstacles: Tensor | None,
                      obstacle_vertices: Tensor | None, human_pos: Tensor | None,
                      human_radius: Tensor | None, human_mask: Tensor | None,
                      max_range: float) -> Tensor:
    """Ranges ``[..., R]`` for unit ray directions ``dirs [..., R, 2]`` from ``origin [..., 2]``
    (the other arguments as :func:`crowdrl.sim.lidar.lidar_scan`'s, broadcast to its batch)."""
    op = EXT.require()
    lead, r = origin.shape[:-1], dirs.shape[-2]
    dtype, dev = origin.dtype, origin.device
    s = lead.numel()
    if obstacles is None:
        verts = torch.zeros(s, 0, 2, 2, dtype=dtype, device=dev)
        counts = torch.zeros(s, 0, dtype=torch.long, device=dev)
    else:
        p, v = obstacles.shape[-3:-1]
        verts = obstacles.to(dtype).expand(*lead, p, v, 2).reshape(s, p, v, 2)
        counts = obstacle_vertices.to(torch.long).expand(*lead, p).reshape(s, p)
    if human_pos is None:
        hpos = torch.zeros(s, 0, 2, dtype=dtype, device=dev)
        hrad = torch.zeros(s, 0, dtype=dtype, device=dev)
        hmask = torch.zeros(s, 0, dtype=torch.bool, device=dev)
    else:
        n = human_pos.shape[-2]
        hpos = human_pos.to(dtype).expand(*lead, n, 2).reshape(s, n, 2)
        hrad = human_radius.to(dtype).expand(*lead, n).reshape(s, n)
        hmask = (torch.ones(s, n, dtype=torch.bool, device=dev) if human_mask is None
                 else human_mask.to(torch.bool).expand(*lead, n).reshape(s, n))
    out = op.lidar_scan(origin.reshape(s, 2).contiguous(),
                        dirs.expand(*lead, r, 2).reshape(s, r, 2).contiguous(),
                        verts.contiguous(), counts.contiguous(), hpos.contiguous(),
                        hrad.contiguous(), hmask.contiguous(), float(max_range))
    return out.reshape(*lead, r)


def _layout(obstacles: Tensor, obstacle_vertices: Tensor, lead: torch.Size,
            dtype: torch.dtype) -> tuple[Tensor, Tensor]:
    """A layout broadcast to the leading shape ``lead``, flat ``[S, P, V, 2]`` / ``[S, P]``."""
    p, v = obstacles.shape[-3:-1]
    s = lead.numel()  # explicit: -1 is ambiguous when there are no polygons (P = 0)
    verts = obstacles.to(dtype).expand(*lead, p, v, 2).reshape(s, p, v, 2).contiguous()
    counts = obstacle_vertices.to(torch.long).expand(*lead, p).reshape(s, p).contiguous()
    return verts, counts


def line_of_sight_native(origin: Tensor, targets: Tensor, obstacles: Tensor,
                         obstacle_vertices: Tensor) -> Tensor:
    """:func:`crowdrl.sim.lidar.line_of_sight` in the C++ kernel (same arguments, broadcast)."""
    op = EXT.require()
    lead = torch.broadcast_shapes(origin.shape[:-1], targets.shape[:-2], obstacles.shape[:-3])
    n, dtype = targets.shape[-2], origin.dtype
    o = origin.expand(*lead, 2).reshape(lead.numel(), 2).contiguous()
    t = targets.to(dtype).expand(*lead, n, 2).reshape(lead.numel(), n, 2).contiguous()
    out = op.line_of_sight(o, t, *_layout(obstacles, obstacle_vertices, lead, dtype))
    return out.reshape(*lead, n)


def point_distance_native(points: Tensor, obstacles: Tensor,
                          obstacle_vertices: Tensor) -> Tensor:
    """:func:`crowdrl.sim.obstacles.point_distance` in the C++ kernel (same arguments, in the
    dtype the torch function promotes them to)."""
    op = EXT.require()
    lead = torch.broadcast_shapes(points.shape[:-2], obstacles.shape[:-3])
    m, dtype = points.shape[-2], torch.promote_types(points.dtype, obstacles.dtype)
    pts = points.to(dtype).expand(*lead, m, 2).reshape(lead.numel(), m, 2).contiguous()
    out = op.point_distance(pts, *_layout(obstacles, obstacle_vertices, lead, dtype))
    return out.reshape(*lead, m)
