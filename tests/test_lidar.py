"""crowdrl.sim.lidar against closed forms: rays on walls and discs, line of sight."""

from __future__ import annotations

import functools
import math

import pytest
import torch

from crowdrl.sim import lidar_native
from crowdrl.sim.lidar import lidar_scan as lidar
from crowdrl.sim.lidar import line_of_sight, ray_angles

# a wall at x = 2 (y in [-3, 3]) and a unit square centred at (-3, 0)
OBST = torch.tensor([[[2.0, -3.0], [2.0, 3.0], [0.0, 0.0], [0.0, 0.0]],
                     [[-3.5, -0.5], [-2.5, -0.5], [-2.5, 0.5], [-3.5, 0.5]]])
NV = torch.tensor([2, 4])


def _backends() -> list[str]:
    return ["torch", "native"] if lidar_native.native_available() else ["torch"]


def test_ray_angles():
    torch.testing.assert_close(ray_angles(4), torch.tensor([0, math.pi / 2, math.pi,
                                                            3 * math.pi / 2]))
    torch.testing.assert_close(ray_angles(3, math.pi), torch.tensor([-math.pi / 2, 0,
                                                                     math.pi / 2]))


@pytest.mark.parametrize("backend", _backends())
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rays_hit_walls_at_known_distances(dtype, backend):
    origin = torch.zeros(2, dtype=dtype)
    lidar_scan = functools.partial(lidar, backend=backend)
    r = lidar_scan(origin, OBST.to(dtype), NV, num_rays=8, max_range=10.0)
    assert r.dtype == dtype and r.shape == (8,)
    # 0: the wall at 2; 45 deg: 2 sqrt 2; 90 deg: nothing; 180: the square's face at 2.5;
    # 135 deg: misses the square (|y| > 0.5 at x = -2.5) and hits nothing
    expected = [2.0, 2 * math.sqrt(2), 10.0, 10.0, 2.5, 10.0, 10.0, 2 * math.sqrt(2)]
    torch.testing.assert_close(r, torch.tensor(expected, dtype=dtype))
    # a short range clips; a heading rotates the rays
    assert lidar_scan(origin, OBST.to(dtype), NV, num_rays=8, max_range=1.5).max() == 1.5
    turned = lidar_scan(origin, OBST.to(dtype), NV, num_rays=8, max_range=10.0,
                        heading=torch.tensor(math.pi, dtype=dtype))
    torch.testing.assert_close(turned, r.roll(4))
    # inside the square: 0 on every ray
    inside = lidar_scan(torch.tensor([-3.0, 0.1], dtype=dtype), OBST.to(dtype), NV, num_rays=4,
                        max_range=10.0)
    assert (inside == 0).all()


@pytest.mark.parametrize("backend", _backends())
def test_rays_hit_human_discs(backend):
    lidar_scan = functools.partial(lidar, backend=backend)
    origin = torch.zeros(1, 2, dtype=torch.float64)  # B = 1
    humans = torch.tensor([[[1.0, 0.0], [0.0, 3.0], [0.0, -1.0]]], dtype=torch.float64)
    radius = torch.tensor([[0.5, 1.0, 0.5]], dtype=torch.float64)
    mask = torch.tensor([[True, True, False]])
    r = lidar_scan(origin, OBST.double(), NV, num_rays=4, max_range=10.0, human_pos=humans,
                   human_radius=radius, human_mask=mask)
    # 0: the disc at (1, 0) before the wall, 0.5; 90 deg: 3 - 1 = 2; 180: the square, 2.5;
    # 270 deg: the masked disc is ignored
    torch.testing.assert_close(r, torch.tensor([[0.5, 2.0, 2.5, 10.0]], dtype=torch.float64))
    # a disc off the ray: the chord formula, first hit at x = 3 - sqrt(1 - 0.6^2) = 2.2
    off = lidar_scan(origin, None, None, num_rays=1, max_range=10.0,
                     human_pos=torch.tensor([[[3.0, 0.6]]], dtype=torch.float64),
                     human_radius=torch.tensor([[1.0]], dtype=torch.float64))
    torch.testing.assert_close(off, torch.tensor([[2.2]], dtype=torch.float64))


@pytest.mark.parametrize("backend", _backends())
def test_batched_layouts(backend):
    lidar_scan = functools.partial(lidar, backend=backend)
    origins = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    per_env = lidar_scan(origins, OBST.expand(2, -1, -1, -1), NV.expand(2, -1), num_rays=8,
                         max_range=10.0)
    shared = lidar_scan(origins, OBST, NV, num_rays=8, max_range=10.0)
    torch.testing.assert_close(per_env, shared)
    # the second env's layout has no wall: ray 0 sees nothing
    nv = torch.tensor([[2, 4], [0, 4]])
    r = lidar_scan(origins, OBST.expand(2, -1, -1, -1), nv, num_rays=8, max_range=10.0)
    assert r[0, 0] == 2.0 and r[1, 0] == 10.0


@pytest.mark.parametrize("backend", _backends())
def test_line_of_sight(backend):
    line_of_sight_ = functools.partial(line_of_sight, backend=backend)
    origin = torch.tensor([0.0, 0.0])
    targets = torch.tensor([[3.0, 0.0], [1.5, 0.0], [-5.0, 0.0], [-5.0, 3.0], [-3.0, 0.0]])
    vis = line_of_sight_(origin, targets, OBST, NV)
    # behind the wall, before it, behind the square, beside the square, inside the square
    assert vis.tolist() == [False, True, False, True, False]
    batched = line_of_sight_(origin.expand(3, 2), targets.expand(3, -1, -1),
                             OBST.expand(3, -1, -1, -1), torch.tensor([[2, 4], [0, 4], [0, 0]]))
    assert batched.tolist() == [[False, True, False, True, False],
                                [True, True, False, True, False],
                                [True] * 5]


def _random_layout(g: torch.Generator, b: int, dtype: torch.dtype) -> tuple[torch.Tensor,
                                                                          torch.Tensor]:
    """``b`` layouts of two boxes and a wall segment in [-4, 4]^2, some box slots padding."""
    centre = torch.rand(b, 3, 1, 2, generator=g, dtype=dtype) * 8 - 4
    half = 0.2 + torch.rand(b, 3, 1, 1, generator=g, dtype=dtype)
    square = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=dtype)
    obst = centre + half * square  # [B, 3, 4, 2]
    obst[:, 2, 2:] = 0.0  # the third polygon a wall segment
    nv = torch.tensor([4, 4, 2]).expand(b, 3).clone()
    nv[::3, 1] = 0  # some padding
    return obst, nv


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_agrees_with_torch(dtype):
    """Random scenes (boxes, walls, humans, headings, a partial FOV): the two backends agree."""
    if not lidar_native.native_available():
        pytest.skip(f"native lidar unavailable: {lidar_native.native_error}")
    g = torch.Generator().manual_seed(0)
    b = 64
    obst, nv = _random_layout(g, b, dtype)
    kw = dict(num_rays=16, max_range=6.0, fov=4.0,
              heading=torch.rand(b, generator=g, dtype=dtype) * 6.3,
              human_pos=torch.rand(b, 5, 2, generator=g, dtype=dtype) * 8 - 4,
              human_radius=0.2 + 0.3 * torch.rand(b, 5, generator=g, dtype=dtype),
              human_mask=torch.rand(b, 5, generator=g) < 0.8)
    origin = torch.rand(b, 2, generator=g, dtype=dtype) * 8 - 4
    a = lidar(origin, obst, nv, backend="torch", **kw)
    n = lidar(origin, obst, nv, backend="native", **kw)
    assert ((a > 0) & (a < 6.0)).float().mean() > 0.2  # the scenes are not empty (26% hits)
    torch.testing.assert_close(n, a, rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-12)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_line_of_sight_and_distance_agree_with_torch(dtype):
    """The native line of sight and distance to the nearest obstacle equal the torch functions'
    on random layouts (points inside, beside and far from the boxes; shared and per-env
    layouts)."""
    from crowdrl.sim.obstacles import point_distance

    if not lidar_native.native_available():
        pytest.skip(f"native lidar unavailable: {lidar_native.native_error}")
    g = torch.Generator().manual_seed(1)
    b = 128
    obst, nv = _random_layout(g, b, dtype)
    origin = torch.rand(b, 2, generator=g, dtype=dtype) * 10 - 5
    targets = torch.rand(b, 7, 2, generator=g, dtype=dtype) * 10 - 5
    vis = [line_of_sight(origin, targets, obst, nv, backend=k) for k in ("torch", "native")]
    assert vis[1].dtype == torch.bool and torch.equal(vis[0], vis[1])
    assert 0.2 < vis[0].float().mean() < 0.95  # both hidden and visible targets occur
    dist = [point_distance(targets, obst, nv, backend=k) for k in ("torch", "native")]
    torch.testing.assert_close(dist[1], dist[0], rtol=0,
                               atol=1e-5 if dtype == torch.float32 else 1e-12)
    assert (dist[0] == 0).any() and (dist[0] > 1).any()  # inside a box and far from all
    shared = point_distance(targets, obst[0], nv[0], backend="native")
    torch.testing.assert_close(shared, point_distance(targets, obst[0], nv[0], backend="torch"),
                               rtol=0, atol=1e-5 if dtype == torch.float32 else 1e-12)
    empty = point_distance(targets, obst[:, :0], nv[:, :0], backend="native")
    assert torch.isinf(empty).all()
