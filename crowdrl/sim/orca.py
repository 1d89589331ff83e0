"""Batched, exact port of RVO2's ORCA velocity selection (agents only, no obstacles).

This follows RVO2 2.0 ``Agent::computeNeighbors``, ``Agent::computeNewVelocity`` and
``linearProgram1/2/3`` line by line (same expressions, comparisons, epsilon and constraint
order), vectorised over every batch element and agent. Vectors are kept as separate ``x`` / ``y``
tensors so that every operation is a plain contiguous elementwise kernel.

The sequential linear programs run as "jump" loops: instead of visiting constraint ``i`` for every
agent, each iteration finds, per agent, the first constraint after the last one it handled that
its current result violates, and solves ``linearProgram1`` for that constraint only. That is
exactly RVO2's sequential semantics (the result only changes at violated constraints), but the
number of Python iterations is the largest number of ``linearProgram1`` calls of any agent, and
the agents without work left are dropped (compacted) as they finish. The lines ``j < i`` that
bound line ``i`` in ``linearProgram1`` are processed as a flat ragged list (``sum(i)`` pairs, not
``M * max(i)``), and each unordered agent pair's ORCA line is evaluated once for both agents.
Each loop iteration syncs once with the host (to know whether any agent has work left).

Computed in float32 on CPU, the outputs are bit-identical to RVO2's (which computes in float32):
all 400 single-step cases and 16 twenty-step rollouts of the shared fixture (see ``rvo_sqrt``).

This is the ``"torch"`` backend of :func:`orca_velocities` (any device; the reference). On CPU
the default ``"auto"`` uses the native C++ backend of :mod:`crowdrl.sim.orca_native` (the same
algorithm one agent at a time; float32 equally bit-identical to RVO2, 10-100x faster).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch
from torch import Tensor

from crowdrl._native import BACKENDS
from crowdrl.sim.orca_common import RVO_EPSILON, OrcaInputs, flatten_inputs, per_batch, rvo_sqrt

if TYPE_CHECKING:
    from crowdrl.sim.orca_obstacles import RVOObstacles

__all__ = ["BACKENDS", "RVO_EPSILON", "orca_velocities"]


_COMPACT_BELOW = 0.8
"""Drop finished agents from the working set once fewer than this fraction are still active."""


class _Lines(NamedTuple):
    """Directed half-plane constraints per agent, ``[M, K]`` each.

    The feasible side of line ``k`` is left of ``direction`` through ``point`` (a velocity ``v``
    violates it when RVO2's ``det(direction, point - v) > 0``). ``valid`` marks the lines that
    exist; the others are padding and never constrain anything.
    """

    px: Tensor
    py: Tensor
    dx: Tensor
    dy: Tensor
    valid: Tensor

    def take(self, idx: Tensor) -> _Lines:
        """Rows ``idx`` of every field (compaction to a subset of agents)."""
        return _Lines(*(t.index_select(0, idx) for t in self))


def _det(ax: Tensor, ay: Tensor, bx: Tensor, by: Tensor) -> Tensor:
    """RVO2 ``det(a, b) = a.x * b.y - a.y * b.x``."""
    return ax * by - ay * bx


def _pair_lines(
    px: Tensor,
    py: Tensor,
    vx: Tensor,
    vy: Tensor,
    radius: Tensor,
    inv_time_horizon: Tensor,
    inv_time_step: Tensor,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """ORCA line direction and ``u`` of agent ``i`` for neighbour ``j``, for pairs ``i < j``.

    ``px, py, vx, vy, radius``: each pair's ``i`` and ``j`` values as ``[2, P, B]`` stacks (index
    0: ``i``, 1: ``j``); the inverse horizons are ``[1, B]``. Follows RVO2's
    ``computeNewVelocity``: no collision (cut-off circle or left / right leg) or collision
    (cut-off circle of the time step), both computed for every pair and merged with ``where``.
    Agent ``j``'s line for ``i`` is exactly the negation (both ``direction`` and ``u``): every
    input difference flips sign and every branch test is invariant, so one evaluation per pair
    serves both agents.
    """
    rel_px = px[1] - px[0]  # relativePosition = other->position_ - position_
    rel_py = py[1] - py[0]
    rel_vx = vx[0] - vx[1]  # relativeVelocity = velocity_ - other->velocity_
    rel_vy = vy[0] - vy[1]
    dist_sq = rel_px * rel_px + rel_py * rel_py
    comb_r = radius[0] + radius[1]
    comb_r_sq = comb_r * comb_r
    no_coll = dist_sq > comb_r_sq

    # No collision: w = relativeVelocity - invTimeHorizon * relativePosition.
    wx = rel_vx - inv_time_horizon * rel_px
    wy = rel_vy - inv_time_horizon * rel_py
    w_len_sq = wx * wx + wy * wy
    dot1 = wx * rel_px + wy * rel_py
    on_cutoff = (dot1 < 0.0) & (dot1 * dot1 > comb_r_sq * w_len_sq)
    # Collision: w = relativeVelocity - invTimeStep * relativePosition, always on the circle.
    cwx = rel_vx - inv_time_step * rel_px
    cwy = rel_vy - inv_time_step * rel_py
    circle = on_cutoff | ~no_coll
    wx = torch.where(no_coll, wx, cwx)
    wy = torch.where(no_coll, wy, cwy)
    inv_t = torch.where(no_coll, inv_time_horizon, inv_time_step)
    w_len = rvo_sqrt(torch.where(no_coll, w_len_sq, cwx * cwx + cwy * cwy))
    inv_w = 1.0 / w_len  # RVO2's Vector2 division multiplies by the inverse
    uwx, uwy = wx * inv_w, wy * inv_w
    s = comb_r * inv_t - w_len
    # Legs: left if det(relativePosition, w) > 0; right = -(mirrored left formula).
    leg = rvo_sqrt((dist_sq - comb_r_sq).clamp_min(0.0))
    inv_d = 1.0 / dist_sq
    left = _det(rel_px, rel_py, wx, wy) > 0.0
    sign_r = torch.where(left, comb_r, -comb_r)
    leg_dx = (rel_px * leg - rel_py * sign_r) * inv_d
    leg_dy = (rel_px * sign_r + rel_py * leg) * inv_d
    leg_dx = torch.where(left, leg_dx, -leg_dx)
    leg_dy = torch.where(left, leg_dy, -leg_dy)
    dot2 = rel_vx * leg_dx + rel_vy * leg_dy
    # direction: (unitW.y, -unitW.x) on a circle; u = s * unitW or dot2 * direction - relVel.
    dx = torch.where(circle, uwy, leg_dx)
    dy = torch.where(circle, -uwx, leg_dy)
    ux = torch.where(circle, s * uwx, dot2 * leg_dx - rel_vx)
    uy = torch.where(circle, s * uwy, dot2 * leg_dy - rel_vy)
    return dx, dy, ux, uy


def _lines_for_agents(
    px: Tensor,
    py: Tensor,
    vx: Tensor,
    vy: Tensor,
    radius: Tensor,
    mask: Tensor,
    neighbor_dist: Tensor,
    max_neighbors: Tensor,
    inv_time_horizon: Tensor,
    inv_time_step: Tensor,
    k: int,
) -> _Lines:
    """RVO2 ``computeNeighbors`` then the agent ORCA lines of ``computeNewVelocity``.

    ``px, py, vx, vy, radius, mask: [B, N]``; ``neighbor_dist, max_neighbors`` (int) and the
    inverse horizons ``[B]``; ``k`` the static number of neighbour slots. Returns ``[B * N, k]``
    lines, neighbours by increasing squared distance (RVO2's insertion-sorted list, which keeps a
    candidate only if strictly closer than the range, shrunk to the farthest kept one once full:
    the ``max_neighbors`` nearest, ties in index order here).
    """
    b, n = px.shape
    dev = px.device
    # Neighbour selection: distSq = absSq(position_ - other->position_) < rangeSq.
    ox = px.unsqueeze(2) - px.unsqueeze(1)
    oy = py.unsqueeze(2) - py.unsqueeze(1)
    d2 = ox * ox + oy * oy
    cand = mask.unsqueeze(2) & mask.unsqueeze(1)
    cand &= ~torch.eye(n, dtype=torch.bool, device=dev)
    cand &= d2 < (neighbor_dist * neighbor_dist).view(b, 1, 1)
    key = d2.masked_fill(~cand, float("inf"))
    key, idx = torch.sort(key, dim=-1, stable=True)
    key, idx = key[..., :k], idx[..., :k]
    valid = (key < float("inf")) & (torch.arange(k, device=dev) < max_neighbors.view(b, 1, 1))

    # One evaluation per unordered pair (i < j), then each agent's sorted slots pick theirs.
    pi, pj = torch.triu_indices(n, n, 1, device=dev)
    npair = pi.shape[0]
    ij = torch.stack((pi, pj))

    def pick(t: Tensor) -> Tensor:  # [2, P, B]: pair-major, batch innermost (contiguous)
        return t.t().contiguous().index_select(0, ij.view(-1)).view(2, npair, b)

    dx, dy, ux, uy = _pair_lines(
        pick(px), pick(py), pick(vx), pick(vy), pick(radius),
        inv_time_horizon.view(1, b), inv_time_step.view(1, b),
    )
    pair_id = torch.zeros(n, n, dtype=torch.long, device=dev)
    pair_id[pi, pj] = torch.arange(npair, device=dev)
    pair_id[pj, pi] = torch.arange(npair, device=dev)
    ar = torch.arange(n, device=dev)
    sign = torch.sign((ar.view(1, n) - ar.view(n, 1)).to(px.dtype))  # +1 above the diagonal
    slot = torch.arange(n, device=dev).view(1, n, 1) * n + idx  # (agent, neighbour)
    slot = slot.reshape(-1)
    flat = pair_id.view(-1).index_select(0, slot).view(b, n * k) * b
    flat = (flat + torch.arange(b, device=dev).view(b, 1)).reshape(-1)
    sg = sign.view(-1).index_select(0, slot)

    def take(t: Tensor) -> Tensor:
        return t.reshape(-1).index_select(0, flat)

    a = b * n
    valid = valid.view(a, k)
    vx1 = vx.reshape(a, 1)
    vy1 = vy.reshape(a, 1)
    # line.point = velocity_ + 0.5 * u. Padding lines get harmless finite values.
    lpx = (vx1 + 0.5 * (sg * take(ux)).view(a, k)).masked_fill(~valid, 0.0)
    lpy = (vy1 + 0.5 * (sg * take(uy)).view(a, k)).masked_fill(~valid, 0.0)
    ldx = (sg * take(dx)).view(a, k).masked_fill(~valid, 1.0)
    ldy = (sg * take(dy)).view(a, k).masked_fill(~valid, 0.0)
    return _Lines(lpx, lpy, ldx, ldy, valid)


def _first_violated(
    lines: _Lines, rx: Tensor, ry: Tensor, start: Tensor, slack: Tensor
) -> tuple[Tensor, Tensor]:
    """First line ``>= start`` with ``det(direction, point - result) > slack``, per agent.

    Returns ``(has, first)``; ``first`` is ``0`` where ``has`` is False. (``argmax`` is slow on
    CPU; the first true column is found as the max of ``K - column`` over the true ones.)
    """
    k = lines.px.shape[1]
    d = _det(lines.dx, lines.dy, lines.px - rx.unsqueeze(1), lines.py - ry.unsqueeze(1))
    ar = torch.arange(k, device=rx.device)
    viol = (d > slack.unsqueeze(1)) & lines.valid & (ar >= start.unsqueeze(1))
    weight = (k - ar).to(torch.uint8 if k < 256 else torch.int32)
    score = (viol * weight).amax(1).long()
    has = score > 0
    return has, torch.where(has, k - score, 0)


def _gather_rows(lines: _Lines, flat: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Point and direction of the lines at flat indices ``row * K + column``."""
    px, py, dx, dy = (t.reshape(-1).index_select(0, flat) for t in lines[:4])
    return px, py, dx, dy


def _pairs_before(line: Tensor, cols: int) -> tuple[Tensor, Tensor]:
    """All ``(row, j)`` with ``j < line[row]``, flattened in row order (``cols = max(line)``).

    The lines ``j < i`` that bound line ``i`` in linearProgram1 form a ragged set; listing them
    flat costs ``sum(line)`` instead of ``M * max(line)`` in everything that follows (typically
    5-10x less). (``nonzero`` rather than ``repeat_interleave``, which always enters the thread
    pool, however small its input.)
    """
    below = torch.arange(cols, device=line.device) < line.unsqueeze(1)
    pairs = below.nonzero()
    return pairs[:, 0], pairs[:, 1]


def _lp1(
    lines: _Lines,
    line: Tensor,
    radius: Tensor,
    opt_x: Tensor,
    opt_y: Tensor,
    direction_opt: bool,
    prefix_valid: bool,
) -> tuple[Tensor, Tensor, Tensor]:
    """RVO2 ``linearProgram1`` on line ``line[m]`` of each agent ``m``; lines ``< line`` bound it.

    ``line[m] = 0`` for rows without work (nothing bounds line 0). ``prefix_valid`` says the valid
    lines of every row are a prefix (so any line before a valid one is valid). Returns
    ``(ok, x, y)``, ``[M]`` each. RVO2 returns early when the interval becomes empty or a parallel
    line excludes it; since ``tLeft`` only grows and ``tRight`` only shrinks, that is the same as
    testing all lines at once and checking the final interval.
    """
    m, k = lines.px.shape
    base = torch.arange(m, device=line.device) * k
    pix, piy, dix, diy = _gather_rows(lines, base + line)
    dot = pix * dix + piy * diy
    disc = dot * dot + radius * radius - (pix * pix + piy * piy)
    sqrt_disc = rvo_sqrt(disc.clamp_min(0.0))
    t_left = -dot - sqrt_disc
    t_right = -dot + sqrt_disc
    fail = disc < 0.0

    cols = int(line.max()) if m > 0 else 0
    if cols > 0:
        row, j = _pairs_before(line, cols)
        flat = base.index_select(0, row) + j
        pjx, pjy, djx, djy = _gather_rows(lines, flat)
        qx, qy = pix.index_select(0, row), piy.index_select(0, row)
        ex, ey = dix.index_select(0, row), diy.index_select(0, row)
        denom = _det(ex, ey, djx, djy)  # det(lines[lineNo].direction, lines[i].direction)
        numer = _det(djx, djy, qx - pjx, qy - pjy)  # det(lines[i].direction, point diff)
        parallel = denom.abs() <= RVO_EPSILON
        use = None if prefix_valid else lines.valid.reshape(-1).index_select(0, flat)
        bad = parallel & (numer < 0.0)
        if use is not None:
            bad &= use
            parallel |= ~use
        fail = fail.index_fill(0, row.masked_select(bad), True)
        t = numer / denom
        right = ~parallel & (denom >= 0.0)
        left = ~parallel & (denom < 0.0)
        inf = torch.full((), float("inf"), dtype=t.dtype, device=t.device)
        t_right = t_right.scatter_reduce(0, row, torch.where(right, t, inf), "amin")
        t_left = t_left.scatter_reduce(0, row, torch.where(left, t, -inf), "amax")
        fail |= t_left > t_right

    if direction_opt:
        ts = torch.where(opt_x * dix + opt_y * diy > 0.0, t_right, t_left)
    else:
        t_opt = dix * (opt_x - pix) + diy * (opt_y - piy)
        ts = torch.where(t_opt < t_left, t_left, torch.where(t_opt > t_right, t_right, t_opt))
    return ~fail, pix + ts * dix, piy + ts * diy


def _project(lines: _Lines, line: Tensor, cols: int, active: Tensor,
             n_obst: Tensor | None = None) -> _Lines:
    """linearProgram3's ``projLines`` for line ``line[m]``: lines ``j < line`` (first ``cols``).

    A line parallel to line ``i`` with the same direction is skipped (``valid`` False, order of the
    others kept); an opposite parallel one goes through the midpoint of the two points. Only rows
    with ``active`` get any valid line. With ``n_obst`` (RVO2's ``numObstLines`` per row, the
    obstacle lines being the first columns), those lines come first unprojected, all of them
    whatever ``line`` is, and only the agent lines ``n_obst <= j < line`` are projected.
    """
    m, k = lines.px.shape
    row = _gather_rows(lines, torch.arange(m, device=line.device) * k + line)
    pix, piy, dix, diy = (t.unsqueeze(1) for t in row)
    px, py = lines.px[:, :cols], lines.py[:, :cols]
    dx, dy = lines.dx[:, :cols], lines.dy[:, :cols]
    determinant = _det(dix, diy, dx, dy)
    parallel = determinant.abs() <= RVO_EPSILON
    same_dir = parallel & (dix * dx + diy * dy > 0.0)
    keep = lines.valid[:, :cols] & (torch.arange(cols, device=line.device) < line.unsqueeze(1))
    keep &= ~same_dir & active.unsqueeze(1)
    s = _det(dx, dy, pix - px, piy - py) / determinant
    ppx = torch.where(parallel, 0.5 * (pix + px), pix + s * dix)
    ppy = torch.where(parallel, 0.5 * (piy + py), piy + s * diy)
    ndx, ndy = dx - dix, dy - diy
    inv_len = 1.0 / rvo_sqrt(ndx * ndx + ndy * ndy)  # normalize(v) = v * (1 / abs(v))
    ndx, ndy = ndx * inv_len, ndy * inv_len
    if n_obst is not None:  # obstacle lines: copied as they are
        obst = torch.arange(cols, device=line.device) < n_obst.unsqueeze(1)
        keep = torch.where(obst, lines.valid[:, :cols] & active.unsqueeze(1), keep)
        ppx, ppy = torch.where(obst, px, ppx), torch.where(obst, py, ppy)
        ndx, ndy = torch.where(obst, dx, ndx), torch.where(obst, dy, ndy)
    return _Lines(
        ppx.masked_fill(~keep, 0.0),
        ppy.masked_fill(~keep, 0.0),
        ndx.masked_fill(~keep, 1.0),
        ndy.masked_fill(~keep, 0.0),
        keep,
    )


class _WorkingSet:
    """The agents still iterating in a sweep over their lines (LP2 / LP3), compacted as they
    finish: while fewer than ``_COMPACT_BELOW`` of the rows have work left, the working tensors
    shrink to those rows and the finished rows' results are written to the full-size outputs."""

    def __init__(self, outputs: tuple[Tensor, ...]) -> None:
        self.outputs = outputs
        self.ids: Tensor | None = None  # rows of the working set in the outputs (None: all)
        self.sparse = False

    def busy(self, has: Tensor) -> bool:
        """Whether any row has work left (``has`` [M] bool); sets :attr:`sparse`."""
        count = int(has.sum())
        self.sparse = count < _COMPACT_BELOW * has.shape[0]
        return count > 0

    def finish(self, current: tuple[Tensor, ...]) -> tuple[Tensor, ...]:
        """The full-size outputs with the working rows' ``current`` values written in."""
        if self.ids is None:
            self.outputs = current
        else:
            self.outputs = tuple(o.index_copy(0, self.ids, c)
                                 for o, c in zip(self.outputs, current, strict=True))
        return self.outputs

    def compact(self, has: Tensor, lines: _Lines, current: tuple[Tensor, ...],
                others: tuple[Tensor, ...]) -> tuple[_Lines, list[Tensor], list[Tensor]]:
        """Keep the rows with work left: the lines, the outputs' ``current`` values and
        ``others`` (per-row tensors), all restricted to them."""
        self.finish(current)
        sel = has.nonzero().squeeze(1)
        self.ids = sel if self.ids is None else self.ids.index_select(0, sel)
        return (lines.take(sel), [t.index_select(0, sel) for t in current],
                [t.index_select(0, sel) for t in others])


def _lp2(
    lines: _Lines,
    radius: Tensor,
    opt_x: Tensor,
    opt_y: Tensor,
    direction_opt: bool,
    prefix_valid: bool,
) -> tuple[Tensor, Tensor, Tensor]:
    """RVO2 ``linearProgram2`` for every agent: ``(x, y, fail_line)``, ``[M]`` each.

    ``fail_line`` is the index of the line whose ``linearProgram1`` failed (the result is then the
    one from before that line, as in RVO2), or ``K`` (RVO2 ``lines.size()``) on success.
    """
    m, k = lines.px.shape
    if direction_opt:
        rx, ry = opt_x * radius, opt_y * radius
    else:
        # absSq(opt) > sqr(radius) ? normalize(opt) * radius : opt
        norm_sq = opt_x * opt_x + opt_y * opt_y
        too_fast = norm_sq > radius * radius
        inv = 1.0 / rvo_sqrt(norm_sq)
        rx = torch.where(too_fast, (opt_x * inv) * radius, opt_x)
        ry = torch.where(too_fast, (opt_y * inv) * radius, opt_y)
    fail = torch.full((m,), k, dtype=torch.long, device=radius.device)
    if m == 0 or k == 0:
        return rx, ry, fail
    work = _WorkingSet((rx, ry, fail))
    start = torch.zeros(m, dtype=torch.long, device=radius.device)
    live = torch.ones(m, dtype=torch.bool, device=radius.device)
    zero = torch.zeros((), dtype=radius.dtype, device=radius.device)

    while True:
        has, first = _first_violated(lines, rx, ry, start, zero.expand(rx.shape))
        has &= live
        if not work.busy(has):
            break
        if work.sparse:
            lines, (rx, ry, fail), (radius, opt_x, opt_y, first, has) = work.compact(
                has, lines, (rx, ry, fail), (radius, opt_x, opt_y, first, has))
        first = first * has
        ok, nx, ny = _lp1(lines, first, radius, opt_x, opt_y, direction_opt, prefix_valid)
        upd = has & ok
        rx = torch.where(upd, nx, rx)
        ry = torch.where(upd, ny, ry)
        fail = torch.where(has & ~ok, first, fail)
        live = upd
        start = first + 1
    return work.finish((rx, ry, fail))


def _lp3(
    lines: _Lines, begin: Tensor, radius: Tensor, rx: Tensor, ry: Tensor,
    n_obst: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """RVO2 ``linearProgram3`` from line ``begin[m]`` for each agent.

    For each line ``i`` that the current result violates by more than the current ``distance``,
    solve ``linearProgram2`` on the projected lines ``j < i`` with direction optimisation along
    the inward normal of line ``i`` (keeping the previous result if that fails), then set
    ``distance = det(direction_i, point_i - result)``. ``n_obst`` (None: 0): RVO2's
    ``numObstLines`` per agent, the first lines, which are kept unprojected (`_project`).
    """
    m, k = lines.px.shape
    work = _WorkingSet((rx, ry))
    distance = torch.zeros_like(rx)
    start = begin
    live = torch.ones(m, dtype=torch.bool, device=rx.device)

    while True:
        has, first = _first_violated(lines, rx, ry, start, distance)
        has &= live
        if not work.busy(has):
            break
        if work.sparse:
            if n_obst is None:
                lines, (rx, ry), (radius, distance, first, has) = work.compact(
                    has, lines, (rx, ry), (radius, distance, first, has))
            else:
                lines, (rx, ry), (radius, distance, first, has, n_obst) = work.compact(
                    has, lines, (rx, ry), (radius, distance, first, has, n_obst))
        first = first * has
        cols = int(first.max())
        if n_obst is not None:
            cols = max(cols, int(n_obst.max()))
        proj = _project(lines, first, cols, has, n_obst)
        rows = torch.arange(rx.shape[0], device=rx.device)
        pix, piy, dix, diy = _gather_rows(lines, rows * k + first)
        nx, ny, proj_fail = _lp2(proj, radius, -diy, dix, True, False)
        upd = has & (proj_fail == cols)
        rx = torch.where(upd, nx, rx)
        ry = torch.where(upd, ny, ry)
        distance = torch.where(has, _det(dix, diy, pix - rx, piy - ry), distance)
        live = has
        start = first + 1
    return work.finish((rx, ry))


def _with_obstacle_lines(lines: _Lines, x: OrcaInputs, obst: RVOObstacles,
                         time_horizon_obst: Tensor) -> tuple[_Lines, Tensor]:
    """Each agent's obstacle lines (`crowdrl.sim.orca_obstacles.obstacle_lines`) followed by
    its agent lines, packed so the valid lines stay a prefix; and the obstacle line counts."""
    from crowdrl.sim.orca_obstacles import obstacle_lines

    opx, opy, odx, ody, n_obst = obstacle_lines(x.pos, x.vel, x.radius, x.max_speed, x.mask,
                                                obst, time_horizon_obst)
    ko, k = opx.shape[1], lines.px.shape[1]
    col = torch.arange(ko + k, device=opx.device)
    obst_col = col < n_obst.unsqueeze(1)
    agent = (col - n_obst.unsqueeze(1)).clamp(0, max(k - 1, 0))  # agent line at each column
    src = torch.where(obst_col, col, ko + agent)
    valid = obst_col | (col - n_obst.unsqueeze(1) < k) & ~obst_col & (
        lines.valid.gather(1, agent) if k > 0 else torch.zeros_like(obst_col))

    def merge(o: Tensor, a: Tensor, fill: float) -> Tensor:
        return torch.cat((o, a), 1).gather(1, src).masked_fill(~valid, fill)

    merged = _Lines(merge(opx, lines.px, 0.0), merge(opy, lines.py, 0.0),
                    merge(odx, lines.dx, 1.0), merge(ody, lines.dy, 0.0), valid)
    return merged, n_obst


def _orca_torch(x: OrcaInputs, obst: RVOObstacles | None = None,
                time_horizon_obst: Tensor | None = None) -> Tensor:
    """The pure-torch implementation (any device, any float dtype): ``[B, N, 2]``. With
    ``obst`` (``B`` layouts) and ``time_horizon_obst [B]``, RVO2's obstacle lines come first."""
    b, n = x.mask.shape
    pos, vel, pref_vel, mask, mn = x.pos, x.vel, x.pref_vel, x.mask, x.max_neighbors
    inv_th = 1.0 / x.time_horizon
    inv_ts = 1.0 / x.dt
    if x.max_neighbors_int is None:
        k = int(mn.max()) if b > 0 else 0
    else:
        k = x.max_neighbors_int
    k = max(0, min(k, n - 1))

    lines = _lines_for_agents(
        pos[..., 0].contiguous(), pos[..., 1].contiguous(),
        vel[..., 0].contiguous(), vel[..., 1].contiguous(),
        x.radius, mask, x.neighbor_dist, mn, inv_th, inv_ts, k,
    )
    n_obst = None
    if obst is not None:
        lines, n_obst = _with_obstacle_lines(lines, x, obst, time_horizon_obst)
        k = lines.px.shape[1]
    speed = x.max_speed.reshape(-1)
    rx, ry, fail_line = _lp2(
        lines, speed, pref_vel[..., 0].reshape(-1), pref_vel[..., 1].reshape(-1),
        False, True,
    )
    failed = (fail_line < k).nonzero().squeeze(1)
    if failed.numel() > 0:
        fx, fy = _lp3(
            lines.take(failed),
            fail_line.index_select(0, failed),
            speed.index_select(0, failed),
            rx.index_select(0, failed),
            ry.index_select(0, failed),
            None if n_obst is None else n_obst.index_select(0, failed),
        )
        rx = rx.index_copy(0, failed, fx)
        ry = ry.index_copy(0, failed, fy)
    out = torch.stack((rx, ry), dim=-1).view(b, n, 2)
    return out.masked_fill(~mask.unsqueeze(-1), 0.0)


def _use_native(backend: str | None, tensors: tuple[Tensor, ...]) -> bool:
    """Whether this call goes to the native backend (`crowdrl._native.NativeExtension.applies`)."""
    from crowdrl.sim import orca_native  # lazy: builds the extension on first use

    return orca_native.EXT.applies(backend, *tensors)


def orca_velocities(
    pos: Tensor,
    vel: Tensor,
    pref_vel: Tensor,
    radius: Tensor,
    max_speed: Tensor,
    *,
    neighbor_dist: float | Tensor,
    max_neighbors: int | Tensor,
    time_horizon: float | Tensor,
    dt: float | Tensor,
    mask: Tensor | None = None,
    obstacles: Tensor | RVOObstacles | None = None,
    obstacle_vertices: Tensor | None = None,
    time_horizon_obst: float | Tensor | None = None,
    backend: str | None = None,
) -> Tensor:
    """New velocities chosen by RVO2's ORCA for every agent (one ``doStep``).

    Args:
        pos, vel, pref_vel: ``[..., N, 2]`` positions, current and preferred velocities.
        radius, max_speed: ``[..., N]``.
        neighbor_dist, time_horizon, dt: Python floats or ``[...]`` tensors (per batch element).
        max_neighbors: int or ``[...]`` integer tensor.
        mask: optional ``[..., N]`` bool, True for real agents. Masked agents are no one's
            neighbour and get zero velocity.
        obstacles, obstacle_vertices: static obstacles (RVO2's ``addObstacle`` for each
            polygon, then ``processObstacles``): ``[..., P, V, 2]`` convex polygons, vertices
            counterclockwise, and ``[..., P]`` vertex counts (0: padding, 2: a wall segment;
            `crowdrl.sim.obstacles`), one layout per batch element, or ``[P, V, 2]`` / ``[P]``
            for all. Or the result of `crowdrl.sim.orca_obstacles.process_obstacles` (then
            ``obstacle_vertices`` is None), which saves processing the layout (host-side, once
            per batch element) on every call. None: no obstacles, bit for bit the obstacle-free
            ORCA.
        time_horizon_obst: RVO2's ``timeHorizonObst`` (float or ``[...]``); None: the
            ``time_horizon``.
        backend: ``"auto"`` (the native C++ backend for CPU float32 / float64 tensors when it
            builds and no input requires grad, else torch; CUDA tensors use torch), ``"torch"``
            or ``"native"`` (no autograd; raises if it does not apply, with the reason); None
            (default): the process default (``"torch"`` with ``CROWDRL_ORCA_NATIVE=0``, else
            ``"auto"``; `crowdrl._native`). Both backends give the same results (float32:
            identical in every test, and bit-identical to RVO2 on the shared fixture; float64:
            to ~1e-9).

    Returns:
        ``[..., N, 2]`` new velocities, in the input dtype (all computation is in that dtype).
    """
    obst = None
    if obstacles is not None:
        obst = _processed_obstacles(obstacles, obstacle_vertices, pos)
        if time_horizon_obst is None:
            time_horizon_obst = time_horizon
    if _use_native(backend, (pos, vel, pref_vel, radius, max_speed)):
        from crowdrl.sim.orca_native import orca_velocities_native

        return orca_velocities_native(
            pos, vel, pref_vel, radius, max_speed, neighbor_dist=neighbor_dist,
            max_neighbors=max_neighbors, time_horizon=time_horizon, dt=dt, mask=mask,
            obstacles=obst, time_horizon_obst=time_horizon_obst,
        )
    x = flatten_inputs(
        pos, vel, pref_vel, radius, max_speed, neighbor_dist, max_neighbors, time_horizon, dt,
        mask,
    )
    if obst is None:
        return _orca_torch(x).reshape(*x.batch_shape, pos.shape[-2], 2)
    obst = obst.expand(x.batch_shape.numel())
    tho = per_batch(time_horizon_obst, x.batch_shape, x.pos)
    return _orca_torch(x, obst, tho).reshape(*x.batch_shape, pos.shape[-2], 2)


def _processed_obstacles(obstacles: Tensor | RVOObstacles, obstacle_vertices: Tensor | None,
                         pos: Tensor) -> RVOObstacles:
    """``orca_velocities``' obstacles as RVO2's processed obstacles (flat batch), in ``pos``'s
    dtype and device."""
    from crowdrl.sim.orca_obstacles import RVOObstacles, process_obstacles

    if isinstance(obstacles, RVOObstacles):
        if obstacle_vertices is not None:
            raise ValueError("obstacle_vertices must be None with processed obstacles")
        if obstacles.edge_f.device != pos.device:
            obstacles = RVOObstacles(*(t.to(pos.device) for t in obstacles))
        # (processed in another dtype, the splits are that dtype's: not RVO2's bit for bit)
        return obstacles._replace(edge_f=obstacles.edge_f.to(pos.dtype))
    if obstacle_vertices is None:
        raise ValueError("obstacle_vertices is required with obstacles (vertex counts [..., P])")
    if obstacles.ndim > 4:
        obstacles = obstacles.reshape(-1, *obstacles.shape[-3:])
        obstacle_vertices = obstacle_vertices.reshape(-1, obstacle_vertices.shape[-1])
    out = process_obstacles(obstacles, obstacle_vertices, dtype=pos.dtype)
    return out if out.edge_f.device == pos.device else RVOObstacles(
        *(t.to(pos.device) for t in out))
