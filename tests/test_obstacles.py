"""Obstacle geometry (crowdrl.sim.obstacles) and the social force's wall term, against closed
forms."""

from __future__ import annotations

import math

import pytest
import torch

from crowdrl.sim import social_force_native
from crowdrl.sim.obstacles import (
    box,
    check_obstacles,
    circles_clear,
    closest_points,
    make_layout,
    point_distance,
    segment_intersection,
    wall_normals,
)
from crowdrl.sim.social_force import WALL_A, WALL_B, social_force_velocities

SQUARE = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]  # counterclockwise
WALL = [[2.0, -3.0], [2.0, 3.0], [0.0, 0.0], [0.0, 0.0]]  # a segment at x = 2 (padded)


def layout(dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """The square and the wall, plus one padding polygon."""
    return (torch.tensor([SQUARE, WALL, [[9.0, 9.0]] * 4], dtype=dtype),
            torch.tensor([4, 2, 0]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_closest_points_and_distances(dtype):
    obst, nv = layout(dtype)
    pts = torch.tensor([[0.0, 3.0], [3.0, 3.0], [0.5, 0.2], [4.0, 0.0]], dtype=dtype)
    closest, dist = closest_points(pts, obst, nv)
    assert closest.dtype == dist.dtype == dtype and dist.shape == (4, 3)
    torch.testing.assert_close(closest[:, 0], torch.tensor(
        [[0.0, 1.0], [1.0, 1.0], [1.0, 0.2], [1.0, 0.0]], dtype=dtype))
    torch.testing.assert_close(dist[:, 0], torch.tensor([2.0, 2 * math.sqrt(2), 0.0, 3.0],
                                                        dtype=dtype))
    torch.testing.assert_close(dist[:, 1], torch.tensor([2.0, 1.0, 1.5, 2.0], dtype=dtype))
    assert torch.isinf(dist[:, 2]).all()  # padding
    torch.testing.assert_close(point_distance(pts, obst, nv), dist[:, :2].amin(-1))
    # discs: clear when the distance exceeds radius + margin
    clear = circles_clear(pts, torch.tensor([1.9, 0.5, 0.1, 1.9], dtype=dtype), obst, nv)
    assert clear.tolist() == [True, True, False, True]
    assert circles_clear(pts, 0.5, obst, nv, margin=1.6).tolist() == [False, False, False, False]


def test_batched_layouts_broadcast():
    obst, nv = layout()
    pts = torch.tensor([[[0.0, 3.0]], [[3.0, 3.0]]])  # [B=2, M=1, 2]
    shared = point_distance(pts, obst, nv)
    per_env = point_distance(pts, obst.expand(2, -1, -1, -1), nv.expand(2, -1))
    assert shared.shape == per_env.shape == (2, 1)
    torch.testing.assert_close(shared, per_env)
    # a second layout without the square
    nv2 = torch.stack((nv, torch.tensor([0, 2, 0])))
    torch.testing.assert_close(point_distance(pts, obst.expand(2, -1, -1, -1), nv2),
                               torch.tensor([[2.0], [1.0]], dtype=torch.float64))


def test_wall_normals():
    obst, nv = layout()
    pts = torch.tensor([[0.0, 3.0], [0.5, 0.2], [3.0, 1.0]])
    normal, signed = wall_normals(pts.double(), obst, nv)
    torch.testing.assert_close(normal[0, 0], torch.tensor([0.0, 1.0], dtype=torch.float64))
    # inside the square: distance -0.5 to the right edge, the normal points out of it (+x)
    torch.testing.assert_close(signed[1, 0], torch.tensor(-0.5, dtype=torch.float64))
    torch.testing.assert_close(normal[1, 0], torch.tensor([1.0, 0.0], dtype=torch.float64))
    # the wall from its right side
    torch.testing.assert_close(normal[2, 1], torch.tensor([1.0, 0.0], dtype=torch.float64))
    assert (normal[:, 2] == 0).all() and torch.isinf(signed[:, 2]).all()


def test_segment_intersection():
    p0 = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    p1 = torch.tensor([[4.0, 0.0], [4.0, 0.0], [1.0, 0.0]])
    q0 = torch.tensor([[1.0, -1.0], [0.0, 1.0], [2.0, -1.0]])
    q1 = torch.tensor([[1.0, 1.0], [4.0, 1.0], [2.0, 1.0]])
    hit, t = segment_intersection(p0, p1, q0, q1)
    assert hit.tolist() == [True, False, False]  # crossing, parallel, beyond the end
    assert t[0].item() == pytest.approx(0.25) and torch.isinf(t[1:]).all()


@pytest.mark.parametrize("verts, n, match", [
    ([[0, 0], [0, 1], [1, 1], [1, 0]], 4, "clockwise"),
    ([[0, 0], [2, 0], [1, 0.2], [1, 2]], 4, "not convex"),
    ([[0, 0], [1, 0], [2, 0], [1, 1]], 4, "collinear"),
    ([[0, 0], [1, 0], [1, 1], [0, 1]], 1, "vertex count out of range"),
    ([[0, 0], [1, 0], [1, 1], [float("nan"), 1]], 4, "non-finite"),
])
def test_check_obstacles_names_the_polygon(verts, n, match):
    obst = torch.tensor([[SQUARE, verts]])  # [B=1, P=2, V=4, 2]: polygon (0, 1) is bad
    with pytest.raises(ValueError, match=rf"^obstacles: polygon \(0, 1\) .*{match}"):
        check_obstacles(obst, torch.tensor([[4, n]]))
    with pytest.raises(ValueError, match="obstacles_vertices must be"):
        check_obstacles(obst, torch.tensor([4, n]))
    check_obstacles(obst[:, :1], torch.tensor([[4]]))  # the square alone is fine


def _backends() -> list[str]:
    out = ["torch"]
    if social_force_native.native_available():
        out.append("native")
    return out


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_wall_force_closed_form(backend, dtype):
    """One human next to one wall segment: v' = v + dt (KI (v_des - v) + A exp((r - d) / B) n)."""
    r, d, dt, ki = 0.3, 0.5, 0.25, 1.0
    pos = torch.tensor([[0.0, d]], dtype=dtype)
    vel = torch.tensor([[0.2, -0.1]], dtype=dtype)
    goal = torch.tensor([[10.0, d]], dtype=dtype)
    wall = torch.tensor([[[-5.0, 0.0], [5.0, 0.0]]], dtype=dtype)
    out = social_force_velocities(pos, vel, goal, torch.tensor([r], dtype=dtype),
                                  torch.tensor([1.0], dtype=dtype), KI=ki, dt=dt,
                                  obstacles=wall, obstacle_vertices=torch.tensor([2]),
                                  backend=backend)
    push = WALL_A * math.exp((r - d) / WALL_B)  # along +y, away from the wall
    expected = [0.2 + dt * ki * (1.0 - 0.2), -0.1 + dt * (ki * (0.0 + 0.1) + push)]
    assert math.hypot(*expected) < 1.0  # not clipped
    torch.testing.assert_close(out[0], torch.tensor(expected, dtype=dtype))
    # Helbing et al. (2000): A = 2000 N / 80 kg, B = 0.08 m
    assert (WALL_A, WALL_B) == (25.0, 0.08)


@pytest.mark.parametrize("backend", _backends())
def test_wall_force_sums_polygons_and_pushes_out(backend):
    obst, nv = layout()
    pos = torch.tensor([[[0.8, 0.0], [1.6, 0.0]]], dtype=torch.float64)  # inside; between
    vel = torch.zeros_like(pos)
    kw = dict(goal=pos.clone(), radius=torch.full((1, 2), 0.3, dtype=torch.float64),
              v_pref=torch.full((1, 2), 1e4, dtype=torch.float64), A=0.0, dt=0.25)
    out = social_force_velocities(pos, vel, obstacles=obst, obstacle_vertices=nv,
                                  backend=backend, **kw)
    f_in = WALL_A * math.exp((0.3 + 0.2) / WALL_B)  # 0.2 m deep: pushed out through x = 1
    f_mid = WALL_A * (math.exp((0.3 - 0.6) / WALL_B) - math.exp((0.3 - 0.4) / WALL_B))
    f_in -= WALL_A * math.exp((0.3 - 1.2) / WALL_B)  # the wall at x = 2 pushes back
    torch.testing.assert_close(out[0, :, 0], 0.25 * torch.tensor([f_in, f_mid],
                                                                 dtype=torch.float64))
    torch.testing.assert_close(out[0, :, 1], torch.zeros(2, dtype=torch.float64))


@pytest.mark.parametrize("backend", _backends())
def test_no_obstacles_is_unchanged(backend):
    g = torch.Generator().manual_seed(0)
    pos = torch.rand(4, 5, 2, generator=g) * 4
    args = (pos, torch.rand(4, 5, 2, generator=g), torch.rand(4, 5, 2, generator=g) * 4,
            torch.full((4, 5), 0.3), torch.ones(4, 5))
    ref = social_force_velocities(*args, backend=backend)
    empty = social_force_velocities(*args, obstacles=torch.zeros(4, 2, 3, 2),
                                    obstacle_vertices=torch.zeros(4, 2, dtype=torch.long),
                                    backend=backend)
    assert torch.equal(ref, empty)
    obst, nv = layout(torch.float32)
    walls = social_force_velocities(*args, obstacles=obst, obstacle_vertices=nv, backend=backend)
    assert not torch.allclose(walls, ref)
    if backend == "native":
        torch.testing.assert_close(walls, social_force_velocities(
            *args, obstacles=obst, obstacle_vertices=nv, backend="torch"))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_wall_term_agrees_with_torch_on_random_scenes(dtype):
    """Many agents per env (more than a vector's lanes), boxes, triangles, walls, padding,
    masked and inactive agents, some inside a box and one on an edge: the native kernel (its
    wall term vectorised over the agents) equals the torch function to rounding."""
    if not social_force_native.native_available():
        pytest.skip(f"native social force unavailable: {social_force_native.native_error}")
    g = torch.Generator().manual_seed(3)
    b, n = 256, 19
    pos = torch.rand(b, n, 2, generator=g, dtype=dtype) * 10 - 5
    pos[:, 0] = torch.tensor([0.0, -1.0], dtype=dtype)  # on the edge y = -1 of the box below
    centre = torch.rand(b, 5, 1, 2, generator=g, dtype=dtype) * 8 - 4
    centre[:, 0] = 0.0
    half = 0.2 + torch.rand(b, 5, 1, 1, generator=g, dtype=dtype)
    half[:, 0] = 1.0
    sq = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=dtype)
    obst = centre + half * sq
    obst[:, 4, 2:] = 0.0  # a wall segment
    nv = torch.tensor([4, 4, 4, 0, 2]).expand(b, 5).clone()
    nv[::2, 1] = 3  # a triangle
    args = dict(vel=torch.rand(b, n, 2, generator=g, dtype=dtype) - 0.5,
                goal=torch.rand(b, n, 2, generator=g, dtype=dtype) * 10 - 5,
                radius=0.2 + 0.2 * torch.rand(b, n, generator=g, dtype=dtype),
                v_pref=0.5 + torch.rand(b, n, generator=g, dtype=dtype),
                mask=torch.rand(b, n, generator=g) < 0.9,
                active=torch.rand(b, n, generator=g) < 0.95, obstacles=obst, obstacle_vertices=nv)
    out = {k: social_force_velocities(pos, backend=k, **args) for k in ("torch", "native")}
    torch.testing.assert_close(out["native"], out["torch"])
    inside = (pos.abs() < 1.0).all(-1) & args["mask"] & args["active"]
    assert inside.any()  # some agents are pushed out of the centre box


def test_make_layout_and_box():
    square = box(0.0, 0.0, 2.0, 2.0)
    assert square == [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
    turned = box(1.0, 2.0, 2.0, 1.0, angle=math.pi / 2)  # counterclockwise still
    obst, nv = make_layout([turned, [(2.0, -3.0), (2.0, 3.0)]], num_polygons=3, max_vertices=5,
                           dtype=torch.float64)
    assert obst.shape == (3, 5, 2) and nv.tolist() == [4, 2, 0]
    torch.testing.assert_close(obst[0, :4], torch.tensor(
        [[1.5, 1.0], [1.5, 3.0], [0.5, 3.0], [0.5, 1.0]], dtype=torch.float64))
    # from (3, 2): the wall at x = 2 (1.0) is nearer than the turned box (x in [0.5, 1.5], 1.5)
    torch.testing.assert_close(point_distance(torch.tensor([[3.0, 2.0]], dtype=torch.float64),
                                              obst, nv), torch.tensor([1.0], dtype=torch.float64))
    with pytest.raises(ValueError, match="^obstacles: polygon \\(0,\\) .*clockwise"):
        make_layout([square[::-1]])
    with pytest.raises(ValueError, match="do not fit"):
        make_layout([square], max_vertices=3)
