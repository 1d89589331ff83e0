"""Static obstacles as data: padded sets of convex polygons, and batched geometry against them.

An obstacle layout is ``obstacles [B, P, V, 2]`` (vertices counterclockwise, padded) with
``obstacle_vertices [B, P]`` (integer vertex counts): 0 = no polygon (padding), 2 = a wall
segment, 3..V = a convex polygon. The unbatched ``[P, V, 2]`` / ``[P]`` form is one layout shared
by every batch element. Vertices past a polygon's count are ignored. Everything here is pure
torch, on the inputs' device and in their float dtype, and broadcasts over leading dimensions;
:func:`point_distance` (what the env asks every step) also has a native CPU twin
(:mod:`crowdrl.sim.lidar_native`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = [
    "box",
    "check_obstacles",
    "circles_clear",
    "closest_points",
    "edges",
    "make_layout",
    "point_distance",
    "segment_intersection",
    "wall_normals",
]

_EPS = 1e-9  # relative tolerance of the convexity / orientation tests


def _cross(ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    return ax * by - ay * bx


def box(cx: float, cy: float, width: float, height: float,
        angle: float = 0.0) -> list[tuple[float, float]]:
    """The four corners of a ``width x height`` rectangle centred at ``(cx, cy)`` and turned by
    ``angle`` radians, counterclockwise (a polygon for :func:`make_layout`)."""
    c, s = math.cos(angle), math.sin(angle)
    half = ((-width / 2, -height / 2), (width / 2, -height / 2), (width / 2, height / 2),
            (-width / 2, height / 2))
    return [(cx + c * x - s * y, cy + s * x + c * y) for x, y in half]


def make_layout(polygons: Sequence[Sequence[Sequence[float]]], *, num_polygons: int | None = None,
                max_vertices: int | None = None, dtype: torch.dtype = torch.float32,
                device: torch.device | str | None = None) -> tuple[Tensor, Tensor]:
    """One layout ``([P, V, 2], [P])`` from polygons given as vertex lists (counterclockwise; two
    vertices: a wall segment), padded to ``num_polygons`` x ``max_vertices`` (default: just
    enough); validated by :func:`check_obstacles`. Stack layouts of one padding for ``[B, ...]``.
    """
    p = len(polygons) if num_polygons is None else num_polygons
    v = max([2] + [len(q) for q in polygons]) if max_vertices is None else max_vertices
    if len(polygons) > p or any(len(q) > v for q in polygons):
        raise ValueError(f"obstacles: {len(polygons)} polygons of up to "
                         f"{max((len(q) for q in polygons), default=0)} vertices do not fit "
                         f"num_polygons={p}, max_vertices={v}")
    verts = torch.zeros(p, v, 2, dtype=dtype, device=device)
    counts = torch.zeros(p, dtype=torch.long, device=device)
    for i, q in enumerate(polygons):
        if len(q):
            verts[i, : len(q)] = torch.as_tensor(q, dtype=dtype, device=device).view(-1, 2)
        counts[i] = len(q)
    check_obstacles(verts, counts)
    return verts, counts


def check_obstacles(obstacles: Tensor, obstacle_vertices: Tensor,
                    name: str = "obstacles") -> None:
    """Raise ValueError (one line, naming the field and the first bad polygon) unless the layout
    is valid: shapes ``[..., P, V, 2]`` / ``[..., P]``, finite vertices, counts 0 or 2..V,
    non-degenerate edges, and every polygon of 3+ vertices convex and counterclockwise.

    Syncs with the host once: call it where a layout is made (a reset), not every step.
    """
    counts = f"{name}_vertices" if name == "obstacles" else f"{name} vertex counts"
    if obstacles.ndim not in (3, 4) or obstacles.shape[-1] != 2:
        raise ValueError(f"{name} must be [P, V, 2] or [B, P, V, 2], got {list(obstacles.shape)}")
    if not obstacles.is_floating_point():
        raise ValueError(f"{name} must be a float tensor, got {obstacles.dtype}")
    if tuple(obstacle_vertices.shape) != tuple(obstacles.shape[:-2]):
        raise ValueError(f"{counts} must be {list(obstacles.shape[:-2])} (obstacles' leading "
                         f"shape), got {list(obstacle_vertices.shape)}")
    if obstacle_vertices.is_floating_point() or obstacle_vertices.dtype == torch.bool:
        raise ValueError(f"{counts} must be an integer tensor, got {obstacle_vertices.dtype}")
    v = obstacles.shape[-2]
    nv = obstacle_vertices.long()

    def fail(bad: Tensor, what: str) -> None:
        if bool(bad.any()):
            idx = tuple(int(i) for i in bad.nonzero()[0])
            raise ValueError(f"{name}: polygon {idx} {what}")

    fail((nv < 0) | (nv == 1) | (nv > v), f"has a vertex count out of range (0 or 2..{v})")
    used = torch.arange(v, device=nv.device) < nv.unsqueeze(-1)
    fail((~torch.isfinite(obstacles).all(-1) & used).any(-1), "has a non-finite vertex")
    a, b, valid = edges(obstacles, obstacle_vertices)
    ex, ey = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    length_sq = ex * ex + ey * ey
    scale = obstacles.detach().abs().amax(dim=(-1, -2)).clamp_min(1.0).unsqueeze(-1)
    fail((valid & (length_sq <= (_EPS * scale) ** 2)).any(-1), "has a zero-length edge")
    # turn at each vertex: cross(edge i, edge i + 1) > 0 for a convex counterclockwise polygon
    poly = nv >= 3
    nx, ny = ex.roll(-1, -1), ey.roll(-1, -1)
    last = (torch.arange(v, device=nv.device) == (nv - 1).clamp_min(0).unsqueeze(-1))
    nx = torch.where(last, ex[..., :1].expand_as(ex), nx)
    ny = torch.where(last, ey[..., :1].expand_as(ey), ny)
    turn = _cross(ex, ey, nx, ny) / (length_sq * (nx * nx + ny * ny)).sqrt().clamp_min(1e-300)
    area2 = _cross(a[..., 0], a[..., 1], b[..., 0], b[..., 1]).masked_fill(~valid, 0).sum(-1)
    fail(poly & (area2 < 0), "is clockwise (vertices must be counterclockwise)")
    fail(poly & ((turn < -_EPS) & valid).any(-1), "is not convex")
    fail(poly & ((turn.abs() <= _EPS) & valid).any(-1), "has collinear consecutive edges")


def edges(obstacles: Tensor, obstacle_vertices: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The polygon edges ``a -> b``, ``[..., P, V, 2]`` each, and ``valid [..., P, V]``.

    Edge ``i`` runs from vertex ``i`` to vertex ``i + 1`` (the last back to vertex 0); a wall
    segment has one edge (vertex 0 -> 1). Invalid edges repeat vertex 0 (finite, zero length).
    """
    v = obstacles.shape[-2]
    nv = obstacle_vertices.to(device=obstacles.device, dtype=torch.long).unsqueeze(-1)
    i = torch.arange(v, device=obstacles.device)
    valid = (i < nv) & ~((nv == 2) & (i == 1))
    nxt = torch.where(i + 1 < nv, i + 1, torch.zeros_like(i))
    a = torch.where(valid.unsqueeze(-1), obstacles, obstacles[..., :1, :])
    b = torch.gather(obstacles, -2, nxt.unsqueeze(-1).expand(*nxt.shape, 2).expand_as(obstacles))
    b = torch.where(valid.unsqueeze(-1), b, obstacles[..., :1, :])
    return a, b, valid


def _inside(points: Tensor, a: Tensor, b: Tensor, valid: Tensor, nv: Tensor) -> Tensor:
    """Whether each point is inside (or on) each convex polygon: ``[..., M, P]`` bool."""
    ex, ey = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    rx = points[..., 0].unsqueeze(-1).unsqueeze(-1) - a[..., 0].unsqueeze(-3)
    ry = points[..., 1].unsqueeze(-1).unsqueeze(-1) - a[..., 1].unsqueeze(-3)
    left = (_cross(ex.unsqueeze(-3), ey.unsqueeze(-3), rx, ry) >= 0) | ~valid.unsqueeze(-3)
    return left.all(-1) & (nv >= 3).unsqueeze(-2)


def _nearest_boundary(points: Tensor, obstacles: Tensor,
                      obstacle_vertices: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``closest [..., M, P, 2]`` boundary points, their distance ``[..., M, P]`` (inf for
    padding polygons) and whether the point is inside ``[..., M, P]``."""
    a, b, valid = edges(obstacles, obstacle_vertices)
    a, b, ev = a.unsqueeze(-4), b.unsqueeze(-4), valid.unsqueeze(-3)  # [..., 1, P, V, 2]
    p = points.unsqueeze(-2).unsqueeze(-2)  # [..., M, 1, 1, 2]
    e = b - a
    t = ((p - a) * e).sum(-1) / (e * e).sum(-1).clamp_min(torch.finfo(e.dtype).tiny)
    q = a + t.clamp(0.0, 1.0).unsqueeze(-1) * e
    d = torch.linalg.vector_norm(p - q, dim=-1).masked_fill(~ev, float("inf"))
    dmin, k = d.min(-1)  # nearest edge per polygon
    closest = torch.gather(q.expand(*d.shape, 2), -2,
                           k.unsqueeze(-1).unsqueeze(-1).expand(*k.shape, 1, 2)).squeeze(-2)
    inside = _inside(points, a.squeeze(-4), b.squeeze(-4), valid,
                     obstacle_vertices.to(device=points.device))
    return closest, dmin, inside


def closest_points(points: Tensor, obstacles: Tensor,
                   obstacle_vertices: Tensor) -> tuple[Tensor, Tensor]:
    """Nearest point of each polygon's boundary to each point, and the distance to the polygon.

    ``points [..., M, 2]`` against a layout ``[..., P, V, 2]`` (leading dimensions broadcast).
    Returns ``closest [..., M, P, 2]`` (on the boundary, also for a point inside) and ``dist
    [..., M, P]``: 0 inside a polygon, ``inf`` for padding polygons.
    """
    closest, dist, inside = _nearest_boundary(points, obstacles, obstacle_vertices)
    return closest, torch.where(inside, torch.zeros_like(dist), dist)


def wall_normals(points: Tensor, obstacles: Tensor,
                 obstacle_vertices: Tensor) -> tuple[Tensor, Tensor]:
    """Outward unit normal and signed distance of each point to each polygon's boundary.

    Returns ``normal [..., M, P, 2]`` (from the nearest boundary point towards the point; out of
    the polygon for a point inside; zero on the boundary itself and for padding) and ``signed
    [..., M, P]`` (negative inside, ``inf`` for padding): what a wall force or an obstacle
    penalty acts along.
    """
    closest, dist, inside = _nearest_boundary(points, obstacles, obstacle_vertices)
    off = points.unsqueeze(-2) - closest
    sign = 1.0 - 2.0 * inside.to(points.dtype)
    ok = torch.isfinite(dist) & (dist > 0)
    scale = torch.where(ok, sign / torch.where(ok, dist, torch.ones_like(dist)),
                        torch.zeros_like(dist))
    return off * scale.unsqueeze(-1), dist * sign


def point_distance(points: Tensor, obstacles: Tensor, obstacle_vertices: Tensor, *,
                   backend: str | None = None) -> Tensor:
    """Distance from each point to the nearest obstacle, ``[..., M]`` (0 inside, inf if none).
    ``backend``: "auto" (the C++ kernel of `crowdrl.sim.lidar_native` for CPU float tensors
    when it builds), "torch", "native", or None: the process default (``"torch"`` with
    ``CROWDRL_LIDAR_NATIVE=0``); they agree to rounding."""
    from crowdrl.sim import lidar_native

    if lidar_native.EXT.applies(backend, points, obstacles, dtype=points.dtype):
        return lidar_native.point_distance_native(points, obstacles, obstacle_vertices)
    dist = closest_points(points, obstacles, obstacle_vertices)[1]
    return dist.amin(-1) if dist.shape[-1] else torch.full_like(points[..., 0], float("inf"))


def circles_clear(centers: Tensor, radii: Tensor | float, obstacles: Tensor,
                  obstacle_vertices: Tensor, margin: float = 0.0) -> Tensor:
    """Whether each disc (``centers [..., M, 2]``, ``radii [..., M]``) keeps more than ``margin``
    from every obstacle (no overlap, not inside): ``[..., M]`` bool, for placing agents."""
    return point_distance(centers, obstacles, obstacle_vertices) > radii + margin


def segment_intersection(p0: Tensor, p1: Tensor, q0: Tensor, q1: Tensor) -> tuple[Tensor, Tensor]:
    """Where segments ``p0 -> p1`` and ``q0 -> q1`` cross (``[..., 2]`` each, broadcast).

    Returns ``(hit, t)``: ``hit [...]`` is True where they intersect (touching counts; parallel
    segments never hit) and ``t`` the fraction along ``p`` of the crossing (``inf`` where no hit),
    so ``p0 + t (p1 - p0)`` is the point: a ray cast is ``t * length``.
    """
    r = p1 - p0
    s = q1 - q0
    w = q0 - p0
    denom = _cross(r[..., 0], r[..., 1], s[..., 0], s[..., 1])
    safe = torch.where(denom == 0, torch.ones_like(denom), denom)
    t = _cross(w[..., 0], w[..., 1], s[..., 0], s[..., 1]) / safe
    u = _cross(w[..., 0], w[..., 1], r[..., 0], r[..., 1]) / safe
    hit = (denom != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return hit, torch.where(hit, t, torch.full_like(t, float("inf")))
