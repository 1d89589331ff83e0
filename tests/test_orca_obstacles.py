"""ORCA with static obstacles against the original RVO2 library.

Both backends (the torch twin and the native kernel) on the shared fixture's 400 single-step
cases and 20 twenty-step rollouts (``orca_rvo2_obstacles.npz``), on 300 cases whose agents touch,
overlap or sit inside obstacles (``orca_rvo2_obstacle_collisions.npz``, made by
``tests/data/rvo2_oracle/``), plus the obstacle processing (RVO2's kd-tree splits) and the API.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from crowdrl.sim import orca_native
from crowdrl.sim.orca import orca_velocities
from crowdrl.sim.orca_obstacles import process_obstacles

N_PAD, P_PAD = 24, 6


@pytest.fixture(scope="module", autouse=True)
def _single_thread(one_thread):
    yield


@pytest.fixture(scope="module")
def rvo2_obst(fixtures_dir) -> dict[str, np.ndarray]:
    path = fixtures_dir / "orca_rvo2_obstacles.npz"
    if not path.exists():
        pytest.fail(f"missing fixture {path}")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _backends() -> list[str]:
    return ["torch", "native"]


def _call(backend: str):
    if backend == "native" and not orca_native.native_available():
        pytest.skip(f"native ORCA backend unavailable: {orca_native.native_error}")
    return functools.partial(orca_velocities, backend=backend)


def _counts(nv: np.ndarray, used: np.ndarray) -> torch.Tensor:
    """Vertex counts with the polygons past ``used`` as padding (0)."""
    return torch.as_tensor(nv) * (torch.arange(nv.shape[-1]) < torch.as_tensor(used)[:, None])


@pytest.fixture(scope="module")
def rvo2_collisions(fixtures_dir) -> dict[str, np.ndarray]:
    path = fixtures_dir / "orca_rvo2_obstacle_collisions.npz"
    if not path.exists():
        pytest.fail(f"missing fixture {path}")
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


def _case_inputs(d: dict[str, np.ndarray], dtype: torch.dtype) -> dict:
    def t(key: str) -> torch.Tensor:
        return torch.as_tensor(d[key]).to(dtype)

    return dict(
        pos=t("pos"), vel=t("vel"), pref_vel=t("pref"), radius=t("radius"),
        max_speed=t("max_speed"), neighbor_dist=t("neighbor_dist"),
        max_neighbors=torch.as_tensor(d["max_neighbors"]), time_horizon=t("time_horizon"),
        dt=t("dt"), mask=torch.arange(d["pos"].shape[1]) < torch.as_tensor(d["n"]).unsqueeze(1),
        obstacles=t("obst"), obstacle_vertices=_counts(d["obst_nv"], d["n_obst"]),
        time_horizon_obst=t("time_horizon_obst"),
    )


def _errors(d: dict[str, np.ndarray], out: torch.Tensor) -> np.ndarray:
    mask = np.arange(d["pos"].shape[1])[None] < d["n"][:, None]
    return np.linalg.norm(out.double().numpy() - d["new_vel"], axis=-1)[mask]


@pytest.mark.parametrize("backend", _backends())
def test_single_step_matches_rvo2_float64(rvo2_obst, backend):
    err = _errors(rvo2_obst, _call(backend)(**_case_inputs(rvo2_obst, torch.float64)))
    frac = {tol: float((err < tol).mean()) for tol in (1e-4, 1e-3, 1e-2)}
    print(f"\nORCA + obstacles float64 ({backend}) vs RVO2, {err.size} agents within tol: {frac}")
    # Measured (both backends): 0.99981 within 1e-4, 1e-3 and 1e-2: one agent of 5234 is off
    # (0.98 m/s; a near-tie that float32 takes one way and float64 the other: float32 matches).
    assert frac[1e-4] >= 0.985
    assert frac[1e-2] >= 0.999


@pytest.mark.parametrize("backend", _backends())
def test_single_step_matches_rvo2_float32_bit_identical(rvo2_obst, backend):
    out = _call(backend)(**_case_inputs(rvo2_obst, torch.float32))
    assert out.dtype == torch.float32
    err = _errors(rvo2_obst, out)
    print(f"\nORCA + obstacles float32 ({backend}): {float((err == 0).mean()):.5f} bit-identical")
    # Measured on CPU: all 5234 agents identical to RVO2's float32 to the last bit.
    assert err.max() == 0.0


@pytest.mark.parametrize("backend", _backends())
def test_collision_branches_match_rvo2(rvo2_collisions, backend):
    """Agents on, across or inside obstacles: every collision branch of the obstacle lines."""
    from crowdrl.sim.obstacles import point_distance

    d = rvo2_collisions
    mask = np.arange(d["pos"].shape[1])[None] < d["n"][:, None]
    dist = point_distance(torch.as_tensor(d["pos"]), torch.as_tensor(d["obst"]),
                          torch.as_tensor(d["obst_nv"])).numpy()
    assert (dist < d["radius"])[mask].mean() > 0.5  # measured: 65% overlap, 15% inside
    # float32: all 2716 agents bit-identical to RVO2 (stored with 9 digits: exact as float32)
    out32 = _call(backend)(**_case_inputs(d, torch.float32)).numpy()
    assert np.abs(out32 - d["new_vel"].astype(np.float32))[mask].max() == 0.0
    err = _errors(d, _call(backend)(**_case_inputs(d, torch.float64)))
    frac = {tol: float((err < tol).mean()) for tol in (1e-4, 1e-2)}
    print(f"\nORCA obstacle collisions float64 ({backend}), {err.size} agents: {frac}")
    # Measured: 0.9956 (torch) / 0.9959 (native) within 1e-4, 0.998 within 1e-2: near-degenerate
    # programs (agents inside polygons) that float32 and float64 decide differently.
    assert frac[1e-4] >= 0.985
    assert frac[1e-2] >= 0.995


def _rollout(d: dict[str, np.ndarray], dtype: torch.dtype, backend: str) -> np.ndarray:
    """The fixture's rollouts: positions ``[Q, 21, N, 2]``; state and ORCA in ``dtype`` (RVO2
    integrates in float32), the preferred velocity from it in float64 as the generator did."""
    orca = _call(backend)
    nd, mn, th, tho, dt = (float(x) for x in d["roll_params"])
    mask = torch.arange(N_PAD) < torch.as_tensor(d["roll_n"]).unsqueeze(1)
    obst = process_obstacles(torch.as_tensor(d["roll_obst"]).to(dtype),
                             _counts(d["roll_obst_nv"], d["roll_n_obst"]))
    pos = torch.as_tensor(d["roll_pos"][:, 0]).to(dtype)
    vel = torch.as_tensor(d["roll_vel"]).to(dtype)
    goal = torch.as_tensor(d["roll_goal"])
    speed = torch.as_tensor(d["roll_max_speed"])
    radius = torch.as_tensor(d["roll_radius"]).to(dtype)
    traj = [pos]
    for _ in range(d["roll_pos"].shape[1] - 1):
        to_goal = goal - pos.double()
        dist = to_goal.norm(dim=-1, keepdim=True)
        pref = torch.where(dist > 1.0, to_goal / dist, to_goal) * speed.unsqueeze(-1)
        vel = orca(pos, vel, pref.to(dtype), radius, speed.to(dtype), neighbor_dist=nd,
                   max_neighbors=int(mn), time_horizon=th, dt=dt, mask=mask, obstacles=obst,
                   time_horizon_obst=tho)
        pos = pos + vel * dt
        traj.append(pos)
    return torch.stack(traj, 1).double().numpy()


@pytest.mark.parametrize("backend", _backends())
def test_rollouts_match_rvo2(rvo2_obst, backend):
    mask = np.arange(N_PAD)[None] < rvo2_obst["roll_n"][:, None]
    err = np.linalg.norm(_rollout(rvo2_obst, torch.float64, backend)[:, -1]
                         - rvo2_obst["roll_pos"][:, -1], axis=-1)[mask]
    frac = {tol: float((err < tol).mean()) for tol in (1e-4, 1e-3, 1e-2)}
    print(f"\nORCA + obstacles rollouts float64 ({backend}), {err.size} humans within tol "
          f"after 20 steps: {frac}")
    # Measured (both backends): 1.0 within 1e-4 (max 2.7e-5 m over all steps).
    assert frac[1e-3] >= 0.98
    assert frac[1e-2] == 1.0
    # float32 (RVO2's own precision): every human within 1e-6 m at every step (measured 3e-7).
    err32 = np.linalg.norm(_rollout(rvo2_obst, torch.float32, backend) - rvo2_obst["roll_pos"],
                           axis=-1)
    assert err32[np.broadcast_to(mask[:, None], err32.shape)].max() < 1e-6


def test_kd_tree_splits_edges(rvo2_obst):
    """RVO2's obstacle tree splits edges that cross a splitting line; the fixture needs that."""
    nv = _counts(rvo2_obst["obst_nv"], rvo2_obst["n_obst"])
    obst = process_obstacles(torch.as_tensor(rvo2_obst["obst"]).float(), nv)
    split = obst.count > nv.sum(1)
    assert int(split.sum()) >= 50  # measured: 119 of 400 cases, 421 extra edges
    # By hand: a wall x in [-1, 1] at y = 0 and a wall from (0, 1) to (0, -3) crossing its line.
    walls = torch.tensor([[[-1.0, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, -3.0]]])
    one = process_obstacles(walls, torch.tensor([2, 2]))
    # 4 edges (one per side of each wall), and the first split line (y = 0) cuts both sides of
    # the second wall at the origin
    assert int(one.count[0]) == 6
    assert torch.equal(one.edge_f[0, 4:, :2], torch.zeros(2, 2))


@pytest.mark.parametrize("backend", _backends())
def test_no_obstacles_is_bit_identical(rvo2, backend):
    """Obstacles with zero vertex counts give exactly the obstacle-free result."""
    from test_orca import _case_inputs as free_inputs

    orca = _call(backend)
    inp = free_inputs(rvo2, torch.float32)
    ref = orca(**inp)
    b = inp["pos"].shape[0]
    empty = orca(**inp, obstacles=torch.zeros(b, 2, 4, 2),
                 obstacle_vertices=torch.zeros(b, 2, dtype=torch.long))
    assert torch.equal(empty, ref)


@pytest.mark.parametrize("backend", _backends())
def test_layout_forms_agree(rvo2_obst, backend):
    """One unbatched layout equals it repeated per batch element, and processed equals raw."""
    orca = _call(backend)
    inp = _case_inputs(rvo2_obst, torch.float64)
    s = int(np.flatnonzero(rvo2_obst["n_obst"] >= 3)[0])
    shared = dict(inp, obstacles=inp["obstacles"][s], obstacle_vertices=inp["obstacle_vertices"][s])
    out = orca(**shared)
    rep = orca(**dict(inp, obstacles=inp["obstacles"][s].expand_as(inp["obstacles"]),
                      obstacle_vertices=inp["obstacle_vertices"][s].expand(400, -1)))
    assert torch.equal(out, rep)
    pre = process_obstacles(inp["obstacles"], inp["obstacle_vertices"])
    raw = orca(**inp)
    assert torch.equal(orca(**dict(inp, obstacles=pre, obstacle_vertices=None)), raw)
    # the obstacles matter: without them the result differs
    free = {k: v for k, v in inp.items() if not k.startswith(("obstacle", "time_horizon_obst"))}
    assert not torch.allclose(orca(**free), raw)


def test_torch_and_native_agree_float64(rvo2_obst):
    if not orca_native.native_available():
        pytest.skip(f"native ORCA backend unavailable: {orca_native.native_error}")
    inp = _case_inputs(rvo2_obst, torch.float64)
    a = orca_velocities(**inp, backend="torch")
    b = orca_velocities(**inp, backend="native")
    assert (a - b).abs().max() < 1e-9


@pytest.mark.parametrize("bad, match", [
    (([[0, 0], [0, 1], [1, 1], [1, 0]], 4), "clockwise"),
    (([[0, 0], [2, 0], [1, 0.2], [1, 2]], 4), "not convex"),
    (([[0, 0], [1, 0], [1, 1], [0, 1]], 1), "vertex count out of range"),
    (([[0, 0], [1, 0], [1, 1], [0, 1]], 5), "vertex count out of range"),
    (([[0, 0], [0, 0], [1, 1], [0, 1]], 2), "zero-length edge"),
])
def test_invalid_layouts_name_the_field(bad, match):
    verts, n = bad
    pos = torch.zeros(1, 2)
    with pytest.raises(ValueError, match=f"^obstacles: polygon .*{match}"):
        orca_velocities(pos, pos, pos, torch.ones(1), torch.ones(1), neighbor_dist=5.0,
                        max_neighbors=5, time_horizon=5.0, dt=0.25,
                        obstacles=torch.tensor([verts], dtype=torch.float32),
                        obstacle_vertices=torch.tensor([n]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_processing_equals_python_reference(rvo2_obst, dtype):
    """The C++ processObstacles twin builds the same edges, splits and tree, to the bit."""
    if not orca_native.native_available():
        pytest.skip(f"native ORCA backend unavailable: {orca_native.native_error}")
    obst = torch.as_tensor(rvo2_obst["obst"]).to(dtype)
    nv = _counts(rvo2_obst["obst_nv"], rvo2_obst["n_obst"])
    ref = process_obstacles(obst, nv, backend="torch")
    fast = process_obstacles(obst, nv, backend="native")
    for name, a, b in zip(ref._fields, ref, fast, strict=True):
        assert a.dtype == b.dtype and torch.equal(a, b), name
