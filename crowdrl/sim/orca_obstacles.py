"""RVO2's static obstacles for :func:`crowdrl.sim.orca.orca_velocities` (torch twin).

Two parts, both following RVO2 2.0 (``RVOSimulator::addObstacle``, ``processObstacles`` /
``KdTree::buildObstacleTree``, ``KdTree::queryObstacleTreeRecursive``,
``Agent::insertObstacleNeighbor`` and the obstacle half of ``Agent::computeNewVelocity``):

* :func:`process_obstacles` turns a polygon layout (`crowdrl.sim.obstacles`) into RVO2's
  processed obstacles: one edge per polygon vertex (a wall segment is two edges, one per side),
  each vertex's convexity and unit direction, and RVO2's obstacle kd-tree, whose construction
  *splits* edges that cross a chosen splitting line (each split adds a vertex, convex, on the
  edge). The splits change the neighbour set and so the result; they are reproduced exactly, in
  the computation dtype. This runs on the host, per batch element, once per layout (in the
  native kernel, ~10 us per layout, or the Python reference here, ~2 ms): pass its result as
  ``obstacles=`` to skip it on every step.
* :func:`obstacle_lines` builds each agent's obstacle ORCA lines: the neighbour edges (facing
  the agent, within ``(time_horizon_obst * max_speed + radius)``), ordered as RVO2 orders them
  (by squared distance; ties in the kd-tree's traversal order, reproduced from each node's side of
  the agent and its subtree sizes), then each edge's line in that order, skipping an edge whose
  velocity obstacle earlier lines already cover. A line does not depend on the ones before it,
  so every slot's line and coverage test are computed at once; only RVO2's sequential choice of
  which lines to add runs slot by slot.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

from crowdrl.sim.obstacles import check_obstacles

__all__ = ["RVOObstacles", "obstacle_lines", "process_obstacles"]

_F = 10  # float fields per edge: p1, p2, dir1, dir2, dir_prev (x, y each)
_I = 4  # int fields per edge: convex1, convex2, left child, right child


class RVOObstacles(NamedTuple):
    """RVO2's processed obstacles, ``E`` edges per batch element (padded).

    ``edge_f [B, E, 10]``: per edge (RVO2 ``Obstacle`` ``o`` with ``o->next_``) the start point,
    the end point, ``o``'s unit direction, ``next``'s unit direction and ``o->previous_``'s unit
    direction. ``edge_i [B, E, 4]`` int64: ``o``'s and ``next``'s convexity (0 / 1) and the
    edge's left / right child in the obstacle kd-tree (-1: none). ``root [B]``, ``count [B]``: the
    tree root (-1: no obstacles) and the number of edges. For the torch twin's neighbour order:
    each edge's ancestors from the root, ``path [B, E, D]`` (node indices) with ``side [B, E,
    D]`` int8 (1: the edge is in that node's left subtree, 2: its right one, 0: padding), and
    ``size [B, E, 2]`` (left / right subtree sizes).
    """

    edge_f: Tensor
    edge_i: Tensor
    root: Tensor
    count: Tensor
    path: Tensor
    side: Tensor
    size: Tensor

    def expand(self, b: int) -> RVOObstacles:
        """The same layout for ``b`` batch elements (from a one-element layout)."""
        if self.count.shape[0] == b:
            return self
        if self.count.shape[0] != 1:
            raise ValueError(f"obstacles: {self.count.shape[0]} layouts for {b} batch elements")
        return RVOObstacles(*(t.expand(b, *t.shape[1:]) for t in self))

    def take(self, idx: Tensor) -> RVOObstacles:
        """The layouts of batch elements ``idx`` (an index tensor)."""
        return RVOObstacles(*(t.index_select(0, idx) for t in self))

    def padded(self, edges: int, depth: int) -> RVOObstacles:
        """The same layouts padded to ``edges`` edge slots and tree ``depth`` (padding edges are
        never a neighbour: beyond ``count``, no tree node links them, zero ancestors)."""
        e, d = self.edge_f.shape[1], self.path.shape[2]
        if e == edges and d == depth:
            return self
        de, dd = edges - e, depth - d
        pad_i = self.edge_i.new_tensor([0, 0, -1, -1]).expand(self.edge_i.shape[0], de, _I)
        return RVOObstacles(
            torch.nn.functional.pad(self.edge_f, (0, 0, 0, de)),
            torch.cat((self.edge_i, pad_i), 1), self.root, self.count,
            torch.nn.functional.pad(self.path, (0, dd, 0, de)),
            torch.nn.functional.pad(self.side, (0, dd, 0, de)),
            torch.nn.functional.pad(self.size, (0, 0, 0, de)))

    def put(self, idx: Tensor, other: RVOObstacles) -> RVOObstacles:
        """A copy with the layouts of batch elements ``idx`` replaced by ``other``'s (one per
        index; both padded to the larger edge count and depth): a partial reset's update."""
        edges = max(self.edge_f.shape[1], other.edge_f.shape[1])
        depth = max(self.path.shape[2], other.path.shape[2])
        mine, new = self.padded(edges, depth), other.padded(edges, depth)
        return RVOObstacles(*(a.index_copy(0, idx, b.to(a.dtype)) for a, b in zip(mine, new,
                                                                                 strict=True)))


def _rvo_normalize(x, y, ft: type) -> tuple:
    """RVO2 ``normalize`` in float type ``ft``: v / abs(v), multiplying with the inverse."""
    inv = ft(1) / np.sqrt(x * x + y * y)
    return x * inv, y * inv


def _left_of(a, b, c):
    """RVO2 ``leftOf(a, b, c)`` = det(a - c, b - a)."""
    return (a[0] - c[0]) * (b[1] - a[1]) - (a[1] - c[1]) * (b[0] - a[0])


def _best_split(ids: list[int], pts: list[tuple], nxt: list[int], eps) -> int:
    """``buildObstacleTreeRecursive``'s choice: the index in ``ids`` of the edge whose line
    splits the others most evenly (fewest on the larger side, then on the smaller)."""
    best, best_key = 0, (len(ids), len(ids))
    for i, oi in enumerate(ids):
        a, b = pts[oi], pts[nxt[oi]]
        left = right = 0
        for j, oj in enumerate(ids):
            if i != j:
                l1, l2 = _left_of(a, b, pts[oj]), _left_of(a, b, pts[nxt[oj]])
                lft = l1 >= -eps and l2 >= -eps
                rgt = not lft and l1 <= eps and l2 <= eps
                left += not rgt
                right += not lft
        key = (max(left, right), min(left, right))
        if key < best_key:
            best, best_key = i, key
    return best


def _process_one(polygons: list[np.ndarray], ft: type) -> tuple[list, list]:
    """RVO2's ``addObstacle`` for each polygon then ``buildObstacleTree``, in float type ``ft``.

    Returns the edges (``_F`` floats and ``_I`` ints each, by RVO2 obstacle id) and the root.
    """
    pts: list[tuple] = []
    nxt: list[int] = []
    prv: list[int] = []
    udir: list[tuple] = []
    convex: list[bool] = []

    for poly in polygons:
        n, base = len(poly), len(pts)
        v = [(ft(x), ft(y)) for x, y in poly]
        for i in range(n):
            j, h = (i + 1) % n, (i - 1) % n
            pts.append(v[i])
            nxt.append(base + j)
            prv.append(base + h)
            udir.append(_rvo_normalize(v[j][0] - v[i][0], v[j][1] - v[i][1], ft))
            convex.append(n == 2 or bool(_left_of(v[h], v[i], v[j]) >= 0))

    eps = ft(1e-5)  # RVO_EPSILON
    children: dict[int, tuple[int, int]] = {}

    def build(ids: list[int]) -> int:
        if not ids:
            return -1
        best = _best_split(ids, pts, nxt, eps)
        oi = ids[best]
        a, b = pts[oi], pts[nxt[oi]]
        lefts: list[int] = []
        rights: list[int] = []
        for j, oj in enumerate(ids):
            if j == best:
                continue
            j1, j2 = pts[oj], pts[nxt[oj]]
            l1, l2 = _left_of(a, b, j1), _left_of(a, b, j2)
            if l1 >= -eps and l2 >= -eps:
                lefts.append(oj)
            elif l1 <= eps and l2 <= eps:
                rights.append(oj)
            else:  # split edge j where it crosses the line through edge i
                ex, ey = b[0] - a[0], b[1] - a[1]
                t = ((ex * (j1[1] - a[1]) - ey * (j1[0] - a[0]))
                     / (ex * (j1[1] - j2[1]) - ey * (j1[0] - j2[0])))
                new, j2_id = len(pts), nxt[oj]
                pts.append((j1[0] + t * (j2[0] - j1[0]), j1[1] + t * (j2[1] - j1[1])))
                prv.append(oj)
                nxt.append(j2_id)
                convex.append(True)
                udir.append(udir[oj])
                nxt[oj] = new
                prv[j2_id] = new
                (lefts, rights)[0 if l1 > 0 else 1].append(oj)
                (rights, lefts)[0 if l1 > 0 else 1].append(new)
        children[oi] = (build(lefts), build(rights))
        return oi

    root = build(list(range(len(pts))))
    rows = []
    for o in range(len(pts)):
        q = nxt[o]
        f = (*pts[o], *pts[q], *udir[o], *udir[q], *udir[prv[o]])
        rows.append(([float(x) for x in f], [int(convex[o]), int(convex[q]), *children[o]]))
    return rows, root


def _tree_order(edge_i: np.ndarray, root: int, count: int) -> tuple[list, np.ndarray]:
    """Each node's ancestors from the root (``(node, 1 | 2)``: via its left / right subtree)
    and the subtree sizes ``[E, 2]``."""
    paths: list[list[tuple[int, int]]] = [[] for _ in range(edge_i.shape[0])]
    size = np.zeros((edge_i.shape[0], 2), dtype=np.int64)

    def walk(node: int, path: list[tuple[int, int]]) -> int:
        if node < 0:
            return 0
        paths[node] = path
        sl = walk(int(edge_i[node, 2]), [*path, (node, 1)])
        sr = walk(int(edge_i[node, 3]), [*path, (node, 2)])
        size[node] = (sl, sr)
        return sl + sr + 1

    if walk(root, []) != count:  # pragma: no cover - every edge is one tree node
        raise AssertionError("obstacle tree does not hold every edge")
    return paths, size


def process_obstacles(obstacles: Tensor, obstacle_vertices: Tensor, *,
                      dtype: torch.dtype | None = None, check: bool = True,
                      backend: str | None = None) -> RVOObstacles:
    """RVO2's ``addObstacle`` (each polygon, in order) + ``processObstacles`` per batch element.

    ``obstacles [B, P, V, 2]`` / ``obstacle_vertices [B, P]`` (or unbatched ``[P, V, 2]`` /
    ``[P]``: a one-element result that :func:`crowdrl.sim.orca.orca_velocities` broadcasts).
    Computed in ``dtype`` (default: the obstacles' float dtype; use the ORCA computation dtype,
    float32 to match RVO2 bit for bit); the result lives on the obstacles' device. Validates the
    layout first (`crowdrl.sim.obstacles.check_obstacles`) unless ``check=False``. The work is
    host-side whatever the device; ``backend`` (`crowdrl._native` conventions, the ORCA
    extension's): the C++ twin (``"auto"`` where it builds) or the Python reference
    (``"torch"``); both give identical results.
    """
    if check:
        check_obstacles(obstacles, obstacle_vertices)
    dtype = obstacles.dtype if dtype is None else dtype
    device = obstacles.device
    if obstacles.ndim == 3:
        obstacles, obstacle_vertices = obstacles.unsqueeze(0), obstacle_vertices.unsqueeze(0)
    from crowdrl.sim import orca_native

    if orca_native.EXT.applies(backend, dtype=dtype, device="cpu"):
        out = orca_native.EXT.require().process_obstacles(
            obstacles.detach().to("cpu", dtype).contiguous(),
            obstacle_vertices.detach().to("cpu", torch.long).contiguous())
        return RVOObstacles(*(t.to(device) for t in out))
    ft = np.float32 if dtype == torch.float32 else np.float64
    verts = obstacles.detach().to("cpu", dtype).numpy()
    counts = obstacle_vertices.detach().cpu().long().numpy()
    per_env = []
    for b in range(verts.shape[0]):
        polys = [verts[b, p, : counts[b, p]] for p in range(verts.shape[1]) if counts[b, p] > 0]
        per_env.append(_process_one(polys, ft))
    b_n = len(per_env)
    e = max([1] + [len(rows) for rows, _ in per_env])
    edge_f = np.zeros((b_n, e, _F), dtype=ft)
    edge_i = np.full((b_n, e, _I), -1, dtype=np.int64)
    edge_i[..., :2] = 0
    size = np.zeros((b_n, e, 2), dtype=np.int64)
    root = np.full(b_n, -1, dtype=np.int64)
    count = np.zeros(b_n, dtype=np.int64)
    paths = []
    for b, (rows, r) in enumerate(per_env):
        count[b], root[b] = len(rows), r
        for k, (f, i) in enumerate(rows):
            edge_f[b, k], edge_i[b, k] = f, i
        if rows:
            p, size[b] = _tree_order(edge_i[b], r, len(rows))
            paths.append(p)
        else:
            paths.append([])
    depth = max([1] + [len(q) for p in paths for q in p])
    path = np.zeros((b_n, e, depth), dtype=np.int64)
    side = np.zeros((b_n, e, depth), dtype=np.int8)
    for b, p in enumerate(paths):
        for k, q in enumerate(p):
            for d, (node, sd) in enumerate(q):
                path[b, k, d], side[b, k, d] = node, sd
    as_t = lambda a: torch.from_numpy(a).to(device)  # noqa: E731
    return RVOObstacles(as_t(edge_f).to(dtype), as_t(edge_i), as_t(root), as_t(count),
                        as_t(path), as_t(side), as_t(size))


def _neighbor_order(pos: Tensor, radius: Tensor, max_speed: Tensor, mask: Tensor,
                    obst: RVOObstacles, time_horizon_obst: Tensor) -> tuple[Tensor, Tensor]:
    """RVO2's obstacle neighbours of every agent: edge indices ``[B, N, E]`` in RVO2's order
    (by squared distance, ties in kd-tree traversal order) and how many are real ``[B, N]``.

    An edge is a neighbour when the agent is on its right (outside; RVO2 ``leftOf < 0``), its
    line and segment are within ``rangeSq = (time_horizon_obst * max_speed + radius)^2`` and the
    traversal reaches it (every ancestor whose far side holds it is within range of its line).
    """
    f = obst.edge_f.unsqueeze(1)  # [B, 1, E, F]
    p1x, p1y, p2x, p2y = f[..., 0], f[..., 1], f[..., 2], f[..., 3]
    px, py = pos[..., 0].unsqueeze(-1), pos[..., 1].unsqueeze(-1)  # [B, N, 1]
    ex, ey = p2x - p1x, p2y - p1y
    left_of = (p1x - px) * ey - (p1y - py) * ex  # leftOf(p1, p2, position)
    len_sq = ex * ex + ey * ey
    dist_sq_line = (left_of * left_of) / len_sq
    # distSqPointLineSegment(p1, p2, position)
    r = ((px - p1x) * ex + (py - p1y) * ey) / len_sq
    qx, qy = px - (p1x + r * ex), py - (p1y + r * ey)
    ax, ay = px - p1x, py - p1y
    bx, by = px - p2x, py - p2y
    dist_sq = torch.where(r < 0.0, ax * ax + ay * ay,
                          torch.where(r > 1.0, bx * bx + by * by, qx * qx + qy * qy))
    rng = time_horizon_obst.unsqueeze(1) * max_speed + radius
    range_sq = (rng * rng).unsqueeze(-1)
    e = obst.edge_f.shape[1]
    valid = (torch.arange(e, device=pos.device) < obst.count.unsqueeze(1)).unsqueeze(1)
    near_left = left_of >= 0.0  # the traversal visits the left subtree first
    b, n, e = left_of.shape
    d = obst.path.shape[-1]
    node = obst.path.reshape(b, 1, e * d).expand(b, n, e * d)  # each edge's ancestors

    def at_ancestors(t: Tensor) -> Tensor:  # [B, N, E] per node -> [B, N, E (edge), D]
        return t.gather(-1, node).view(b, n, e, d)

    side = obst.side.unsqueeze(1)  # [B, 1, E, D]
    nl = at_ancestors(near_left)
    far = ((side == 1) & ~nl) | ((side == 2) & nl)  # the edge is on the ancestor's far side
    reached = ~(far & ~at_ancestors(dist_sq_line < range_sq)).any(-1)
    cand = valid & mask.unsqueeze(-1) & (left_of < 0.0) & (dist_sq_line < range_sq)
    cand &= reached & (dist_sq < range_sq)
    size = obst.size.unsqueeze(1)  # [B, 1, E, 2]
    near_size = torch.where(near_left, size[..., 0], size[..., 1])  # [B, N, E]
    rank = (far * (at_ancestors(near_size) + 1)).sum(-1) + near_size
    by_rank = torch.argsort(rank, dim=-1)
    key = dist_sq.masked_fill(~cand, float("inf")).gather(-1, by_rank)
    key, idx = torch.sort(key, dim=-1, stable=True)
    return by_rank.gather(-1, idx), (key < float("inf")).sum(-1)


def _normalize(x: Tensor, y: Tensor) -> tuple[Tensor, Tensor]:
    """RVO2 ``normalize``: ``v * (1 / abs(v))``."""
    from crowdrl.sim.orca_common import rvo_sqrt

    inv = 1.0 / rvo_sqrt(x * x + y * y)
    return x * inv, y * inv


def _edge_line(f: Tensor, c1: Tensor, c2: Tensor, px: Tensor, py: Tensor, vx: Tensor,
               vy: Tensor, rad: Tensor, inv: Tensor) -> tuple[Tensor, ...]:
    """The ORCA line of one obstacle edge per agent (RVO2 ``computeNewVelocity``'s loop body
    after the coverage test): ``(point x, point y, direction x, direction y, has_line)``.

    ``f [M, F]`` the edge's floats, ``c1, c2 [M]`` bool the convexity of its two vertices; the
    agent's position, velocity, radius and ``1 / time_horizon_obst`` ``[M]``. Every branch is
    evaluated and merged with ``where``, with RVO2's expressions.
    """
    p1x, p1y, p2x, p2y = f[:, 0], f[:, 1], f[:, 2], f[:, 3]
    d1x, d1y, d2x, d2y = f[:, 4], f[:, 5], f[:, 6], f[:, 7]
    r1x, r1y = p1x - px, p1y - py  # relativePosition1
    r2x, r2y = p2x - px, p2y - py
    dist_sq1 = r1x * r1x + r1y * r1y
    dist_sq2 = r2x * r2x + r2y * r2y
    rad_sq = rad * rad
    ox, oy = p2x - p1x, p2y - p1y  # obstacleVector
    s = ((-r1x) * ox + (-r1y) * oy) / (ox * ox + oy * oy)
    lx, ly = -r1x - s * ox, -r1y - s * oy
    dist_sq_line = lx * lx + ly * ly
    zero = torch.zeros_like(px)

    # Collisions: with the left vertex, the right vertex or the segment (point 0).
    hit1 = (s < 0.0) & (dist_sq1 <= rad_sq)
    hit2 = ~hit1 & (s > 1.0) & (dist_sq2 <= rad_sq)
    hit_seg = ~hit1 & ~hit2 & (s >= 0.0) & (s < 1.0) & (dist_sq_line <= rad_sq)
    h1x, h1y = _normalize(-r1y, r1x)
    h2x, h2y = _normalize(-r2y, r2x)
    det2 = r2x * d2y - r2y * d2x  # det(relativePosition2, obstacle2->direction_)
    hit_line = (hit1 & c1) | (hit2 & c2 & (det2 >= 0.0)) | hit_seg
    hit_dx = torch.where(hit1, h1x, torch.where(hit2, h2x, -d1x))
    hit_dy = torch.where(hit1, h1y, torch.where(hit2, h2y, -d1y))

    # Legs. Obliquely viewed, one vertex defines both (obstacle1 = obstacle2 = that vertex).
    free = ~hit1 & ~hit2 & ~hit_seg
    obl1 = free & (s < 0.0) & (dist_sq_line <= rad_sq)
    obl2 = free & ~obl1 & (s > 1.0) & (dist_sq_line <= rad_sq)
    same = obl1 | obl2
    skip = (obl1 & ~c1) | (obl2 & ~c2)  # a non-convex defining vertex: no line

    legs = _edge_legs(f, c1, c2, r1x, r1y, r2x, r2y, dist_sq1, dist_sq2, rad, obl1, obl2)
    fdx, fdy, fpx, fpy, fhas = _leg_projection(legs, same, px, py, vx, vy, rad, inv)
    dx = torch.where(~free, hit_dx, fdx)
    dy = torch.where(~free, hit_dy, fdy)
    lpx = torch.where(~free, zero, fpx)
    lpy = torch.where(~free, zero, fpy)
    has = torch.where(~free, hit_line, ~skip & fhas)
    return lpx, lpy, dx, dy, has


class _Legs(NamedTuple):
    """An edge's two legs (directions; ``*_foreign``: replaced by the neighbouring edge's) and
    its effective obstacle1 / obstacle2 points, with obstacle1's direction."""

    left_x: Tensor
    left_y: Tensor
    right_x: Tensor
    right_y: Tensor
    left_foreign: Tensor
    right_foreign: Tensor
    q1x: Tensor
    q1y: Tensor
    q2x: Tensor
    q2y: Tensor
    e1x: Tensor
    e1y: Tensor


def _edge_legs(f: Tensor, c1: Tensor, c2: Tensor, r1x: Tensor, r1y: Tensor, r2x: Tensor,
               r2y: Tensor, dist_sq1: Tensor, dist_sq2: Tensor, rad: Tensor, obl1: Tensor,
               obl2: Tensor) -> _Legs:
    """`_edge_line`'s legs of an edge not collided with (RVO2's "compute legs" block; ``obl1``
    / ``obl2``: viewed obliquely, one vertex defines both)."""
    from crowdrl.sim.orca_common import rvo_sqrt

    p1x, p1y, p2x, p2y = f[:, 0], f[:, 1], f[:, 2], f[:, 3]
    d1x, d1y, d2x, d2y, dpx, dpy = f[:, 4], f[:, 5], f[:, 6], f[:, 7], f[:, 8], f[:, 9]
    rad_sq = rad * rad

    def legs(rx: Tensor, ry: Tensor, dist_sq: Tensor) -> tuple[Tensor, ...]:
        leg = rvo_sqrt(dist_sq - rad_sq)
        inv_d = 1.0 / dist_sq
        return ((rx * leg - ry * rad) * inv_d, (rx * rad + ry * leg) * inv_d,  # left
                (rx * leg + ry * rad) * inv_d, (-rx * rad + ry * leg) * inv_d)  # right

    a1l_x, a1l_y, a1r_x, a1r_y = legs(r1x, r1y, dist_sq1)
    a2l_x, a2l_y, a2r_x, a2r_y = legs(r2x, r2y, dist_sq2)
    left_x = torch.where(obl2, a2l_x, torch.where(obl1 | c1, a1l_x, -d1x))
    left_y = torch.where(obl2, a2l_y, torch.where(obl1 | c1, a1l_y, -d1y))
    right_x = torch.where(obl1, a1r_x, torch.where(obl2 | c2, a2r_x, d1x))
    right_y = torch.where(obl1, a1r_y, torch.where(obl2 | c2, a2r_y, d1y))
    # the effective obstacle1 / obstacle2 (points, convexity, directions, left neighbour's)
    q1x, q1y = torch.where(obl2, p2x, p1x), torch.where(obl2, p2y, p1y)
    q2x, q2y = torch.where(obl1, p1x, p2x), torch.where(obl1, p1y, p2y)
    cv1 = torch.where(obl2, c2, c1)
    cv2 = torch.where(obl1, c1, c2)
    e1x, e1y = torch.where(obl2, d2x, d1x), torch.where(obl2, d2y, d1y)
    e2x, e2y = torch.where(obl1, d1x, d2x), torch.where(obl1, d1y, d2y)
    enx, eny = torch.where(obl2, d1x, dpx), torch.where(obl2, d1y, dpy)

    # Legs never point into the neighbouring edge at a convex vertex (then "foreign").
    left_foreign = cv1 & (left_x * (-eny) - left_y * (-enx) >= 0.0)
    left_x = torch.where(left_foreign, -enx, left_x)
    left_y = torch.where(left_foreign, -eny, left_y)
    right_foreign = cv2 & (right_x * e2y - right_y * e2x <= 0.0)
    right_x = torch.where(right_foreign, e2x, right_x)
    right_y = torch.where(right_foreign, e2y, right_y)
    return _Legs(left_x, left_y, right_x, right_y, left_foreign, right_foreign,
                 q1x, q1y, q2x, q2y, e1x, e1y)


def _leg_projection(lg: _Legs, same: Tensor, px: Tensor, py: Tensor, vx: Tensor, vy: Tensor,
                    rad: Tensor, inv: Tensor) -> tuple[Tensor, ...]:
    """`_edge_line`'s line from the velocity's projection on the cut-off circles, the cut-off
    segment or a leg (RVO2's last blocks): ``(direction x, y, point x, y, has_line)``."""
    left_x, left_y, right_x, right_y = lg.left_x, lg.left_y, lg.right_x, lg.right_y
    lcx, lcy = inv * (lg.q1x - px), inv * (lg.q1y - py)  # cut-off centres
    rcx, rcy = inv * (lg.q2x - px), inv * (lg.q2y - py)
    cvx, cvy = rcx - lcx, rcy - lcy
    wlx, wly = vx - lcx, vy - lcy
    wrx, wry = vx - rcx, vy - rcy
    t = torch.where(same, torch.full_like(px, 0.5),
                    (wlx * cvx + wly * cvy) / (cvx * cvx + cvy * cvy))
    t_left = wlx * left_x + wly * left_y
    t_right = wrx * right_x + wry * right_y
    ri = rad * inv

    on_left_circle = ((t < 0.0) & (t_left < 0.0)) | (same & (t_left < 0.0) & (t_right < 0.0))
    on_right_circle = ~on_left_circle & (t > 1.0) & (t_right < 0.0)
    ulx, uly = _normalize(wlx, wly)
    urx, ury = _normalize(wrx, wry)
    circ_ux = torch.where(on_left_circle, ulx, urx)
    circ_uy = torch.where(on_left_circle, uly, ury)
    circ_cx = torch.where(on_left_circle, lcx, rcx)
    circ_cy = torch.where(on_left_circle, lcy, rcy)

    inf = torch.full_like(px, float("inf"))
    ccx, ccy = vx - (lcx + t * cvx), vy - (lcy + t * cvy)
    dist_cut = torch.where((t < 0.0) | (t > 1.0) | same, inf, ccx * ccx + ccy * ccy)
    llx, lly = vx - (lcx + t_left * left_x), vy - (lcy + t_left * left_y)
    dist_left = torch.where(t_left < 0.0, inf, llx * llx + lly * lly)
    rrx, rry = vx - (rcx + t_right * right_x), vy - (rcy + t_right * right_y)
    dist_right = torch.where(t_right < 0.0, inf, rrx * rrx + rry * rry)
    on_cut = (dist_cut <= dist_left) & (dist_cut <= dist_right)
    on_left = ~on_cut & (dist_left <= dist_right)
    on_right = ~on_cut & ~on_left
    ldx = torch.where(on_cut, -lg.e1x, torch.where(on_left, left_x, -right_x))
    ldy = torch.where(on_cut, -lg.e1y, torch.where(on_left, left_y, -right_y))
    base_x = torch.where(on_right, rcx, lcx)
    base_y = torch.where(on_right, rcy, lcy)
    leg_px, leg_py = base_x + ri * (-ldy), base_y + ri * ldx
    leg_line = ~(on_left & lg.left_foreign) & ~(on_right & lg.right_foreign)

    circle = on_left_circle | on_right_circle
    return (torch.where(circle, circ_uy, ldx), torch.where(circle, -circ_ux, ldy),
            torch.where(circle, circ_cx + ri * circ_ux, leg_px),
            torch.where(circle, circ_cy + ri * circ_uy, leg_py), circle | leg_line)


def _covers(lines: tuple[Tensor, ...], f: Tensor, real: Tensor, px: Tensor, py: Tensor,
            inv: Tensor, ri: Tensor) -> Tensor:
    """RVO2's ``alreadyCovered`` test of each real slot's edge against the lines of the slots
    before it: ``[M, K (edge), K (line)]`` bool, True where both edge vertices ``q`` satisfy
    ``det(inv * (q - position) - point, direction) - inv * radius >= -RVO_EPSILON``. Evaluated
    on the ``(slot, earlier slot)`` pairs only (a ragged set, ~n^2 / 2 per agent)."""
    from crowdrl.sim.orca_common import RVO_EPSILON

    m, k = real.shape
    cols = torch.arange(k, device=real.device)
    pairs = (real.unsqueeze(2) & (cols < cols.unsqueeze(1))).view(-1).nonzero().squeeze(1)
    agent = pairs // (k * k)
    edge = pairs // k  # agent * K + slot
    line = agent * k + pairs % k  # agent * K + earlier slot
    lpx, lpy, ldx, ldy = (t.reshape(-1).index_select(0, line) for t in lines)
    px, py, inv, ri = (t.index_select(0, agent) for t in (px, py, inv, ri))
    fe = f.view(m * k, -1).index_select(0, edge)
    ok = None
    for qx, qy in ((fe[:, 0], fe[:, 1]), (fe[:, 2], fe[:, 3])):
        wx = inv * (qx - px) - lpx
        wy = inv * (qy - py) - lpy
        test = (wx * ldy - wy * ldx) - ri >= -RVO_EPSILON
        ok = test if ok is None else ok & test
    out = torch.zeros(m * k * k, dtype=torch.bool, device=real.device)
    return out.index_copy(0, pairs, ok).view(m, k, k)


def obstacle_lines(pos: Tensor, vel: Tensor, radius: Tensor, max_speed: Tensor, mask: Tensor,
                   obst: RVOObstacles, time_horizon_obst: Tensor) -> tuple[Tensor, ...]:
    """Every agent's obstacle ORCA lines, in RVO2's order: ``(px, py, dx, dy) [B * N, K]`` and
    their number ``count [B * N]`` (the lines are the first ``count`` columns).

    ``pos, vel [B, N, 2]``, ``radius, max_speed, mask [B, N]``, ``obst`` for ``B`` elements,
    ``time_horizon_obst [B]``. RVO2 visits the neighbour edges in order and skips one whose
    velocity obstacle the lines added so far already cover; a line does not depend on the lines
    before it, so every slot's candidate line and every (edge, line) coverage test are computed
    at once, and only the choice of which lines are added runs slot by slot (a few small
    kernels each), before the added lines are packed to the front.
    """
    b, n = mask.shape
    a = b * n
    order, n_cand = _neighbor_order(pos, radius, max_speed, mask, obst, time_horizon_obst)
    k = int(n_cand.max()) if a > 0 else 0
    dev, dt = pos.device, pos.dtype
    if k == 0:
        zero = torch.zeros(a, 0, dtype=dt, device=dev)
        return zero, zero, zero, zero, torch.zeros(a, dtype=torch.long, device=dev)
    sel = order[..., :k].reshape(b, n * k)
    f = obst.edge_f.gather(1, sel.unsqueeze(-1).expand(-1, -1, _F)).view(a, k, _F)
    ci = obst.edge_i.gather(1, sel.unsqueeze(-1).expand(-1, -1, _I)).view(a, k, _I)

    real = torch.arange(k, device=dev) < n_cand.reshape(a, 1)  # [A, K]
    flat = real.reshape(-1).nonzero().squeeze(1)  # only the real (agent, slot) pairs
    agent = flat // k

    def per_slot(t: Tensor) -> Tensor:  # [B, N] -> one value per real pair
        return t.reshape(a).index_select(0, agent)

    px, py = pos[..., 0].reshape(a), pos[..., 1].reshape(a)
    inv = (1.0 / time_horizon_obst).unsqueeze(1).expand(b, n).reshape(a)
    cf = ci.view(a * k, _I).index_select(0, flat)
    *vals, has = _edge_line(f.view(a * k, _F).index_select(0, flat), cf[:, 0] > 0, cf[:, 1] > 0,
                            per_slot(px), per_slot(py), per_slot(vel[..., 0]),
                            per_slot(vel[..., 1]), per_slot(radius), per_slot(inv))
    fill = (0.0, 0.0, 1.0, 0.0)  # padding: harmless finite lines
    lines = tuple(torch.full((a * k,), v, dtype=dt, device=dev).index_copy(0, flat, t).view(a, k)
                  for t, v in zip(vals, fill, strict=True))
    cover = _covers(lines, f, real, px, py, inv, inv * radius.reshape(a))  # [A, K, K]
    added = torch.zeros(a * k, dtype=torch.bool, device=dev).index_copy(0, flat, has).view(a, k)
    for slot in range(1, k):  # (slot 0: nothing to be covered by)
        covered = (cover[:, slot, :slot] & added[:, :slot]).any(1)
        added[:, slot] &= ~covered
    # pack the added lines to the front, in slot order
    idx = torch.sort((~added).to(torch.uint8), dim=1, stable=True)[1]
    count = added.sum(1)
    keep = torch.arange(k, device=dev) < count.unsqueeze(1)
    out = [t.gather(1, idx).masked_fill(~keep, v) for t, v in zip(lines, fill, strict=True)]
    return (*out, count)
