"""The native (C++) ORCA backend against RVO2's outputs (shared fixture) and the torch backend.

The first run on a machine compiles the extension (about 20-60 s, then cached in torch's
extensions directory); the tests themselves take a few seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from test_orca import KINDS, _case_inputs, _errors, _single_case

from crowdrl.sim import orca_native
from crowdrl.sim.orca import orca_velocities

KW = dict(neighbor_dist=10.0, max_neighbors=19, time_horizon=5.0, dt=0.25)


@pytest.fixture(scope="module", autouse=True)
def _native_and_one_thread(one_thread):
    """Skip without the extension (with the build error); run single-threaded by default."""
    if not orca_native.native_available():
        pytest.skip(f"native ORCA backend unavailable: {orca_native.native_error}")
    yield


def native(*args, **kwargs) -> torch.Tensor:
    return orca_velocities(*args, **kwargs, backend="native")


def reference(*args, **kwargs) -> torch.Tensor:
    return orca_velocities(*args, **kwargs, backend="torch")


def crossing(b: int, n: int, seed: int, dtype=torch.float64) -> dict[str, torch.Tensor]:
    """Random mid-crossing states: agents from a circle of radius 4 toward the opposite side,
    30-70% of the way (dense centre with overlaps, most agents in conflict)."""
    g = torch.Generator().manual_seed(seed)

    def rand(*shape):
        return torch.rand(*shape, generator=g, dtype=torch.float64)

    angle = rand(b, n) * 2 * math.pi
    start = 4.0 * torch.stack((angle.cos(), angle.sin()), -1) + rand(b, n, 2) - 0.5
    pos = start - (0.6 + 0.8 * rand(b, n, 1)) * start  # goal = -start
    unit = -start / start.norm(dim=-1, keepdim=True)
    speed = 0.5 + rand(b, n)
    vel = unit * (speed.unsqueeze(-1) * rand(b, n, 1)) + 0.2 * (rand(b, n, 2) - 0.5)
    state = dict(pos=pos, vel=vel, pref_vel=unit, radius=0.46 + 0.2 * rand(b, n),
                 max_speed=speed)
    return {k: v.to(dtype) for k, v in state.items()}


# --- RVO2 fixture (same thresholds as tests/test_orca.py) ---------------------------------------


def test_single_step_matches_rvo2_float64(rvo2):
    out = native(**_case_inputs(rvo2, torch.float64))
    err, kind = _errors(rvo2, out)
    frac = {tol: float((err < tol).mean()) for tol in (1e-4, 1e-3, 1e-2)}
    print(f"\nnative ORCA float64 vs RVO2, fraction of agents within tol: {frac}")
    for k in range(4):
        e = err[kind == k]
        print(f"  kind {k} ({KINDS[k]}, {e.size} agents): "
              f"{ {tol: float((e < tol).mean()) for tol in (1e-4, 1e-2)} }")
    # Measured: the torch backend's figures (0.99421 / 0.99807 / 0.99923).
    assert frac[1e-4] >= 0.99
    assert frac[1e-2] >= 0.999
    for k in range(4):
        e = err[kind == k]
        assert (e < 1e-4).mean() >= 0.985, k
        assert (e < 1e-2).mean() >= 0.998, k


def test_single_step_matches_rvo2_float32_bit_identical(rvo2):
    out = native(**_case_inputs(rvo2, torch.float32))
    assert out.dtype == torch.float32
    err, _ = _errors(rvo2, out)
    print(f"\nnative ORCA float32 vs RVO2: {float((err == 0).mean()):.5f} bit-identical")
    # Measured: all 7776 agents identical to the last bit (like RVO2, it computes in float).
    assert err.max() == 0.0


def _rollout(d: dict[str, np.ndarray], dtype: torch.dtype) -> torch.Tensor:
    """As tests/test_orca.py's: float64 state, ORCA in ``dtype``; positions ``[Q, 21, 20, 2]``."""
    pos = torch.as_tensor(d["roll_pos"][:, 0])
    vel = torch.as_tensor(d["roll_vel"][:, 0])
    goal = torch.as_tensor(d["roll_goal"])
    radius, speed, nd = (torch.as_tensor(d[k]).to(dtype)
                         for k in ("roll_radius", "roll_max_speed", "roll_neighbor_dist"))
    traj = [pos]
    for _ in range(d["roll_pos"].shape[1] - 1):
        to_goal = goal - pos
        dist = to_goal.norm(dim=-1, keepdim=True)
        pref = torch.where(dist > 1.0, to_goal / dist, to_goal)
        vel = native(pos.to(dtype), vel.to(dtype), pref.to(dtype), radius, speed,
                     neighbor_dist=nd, max_neighbors=pos.shape[-2] - 1, time_horizon=5.0,
                     dt=0.25).double()
        pos = pos + vel * 0.25
        traj.append(pos)
    return torch.stack(traj, dim=1)


def test_rollouts_match_rvo2(rvo2):
    err = np.linalg.norm(_rollout(rvo2, torch.float64)[:, -1].numpy() - rvo2["roll_pos"][:, -1],
                         axis=-1)
    frac = {tol: float((err < tol).mean()) for tol in (1e-4, 1e-3, 1e-2)}
    print(f"\nnative ORCA rollouts (float64), humans within tol after 20 steps: {frac}")
    assert frac[1e-3] >= 0.98
    assert frac[1e-2] == 1.0
    # float32: every human at every step identical to RVO2 to the last bit.
    assert np.abs(_rollout(rvo2, torch.float32).numpy() - rvo2["roll_pos"]).max() == 0.0


def test_torch_backend_still_matches_rvo2(rvo2):
    """tests/test_orca.py calls the default ("auto", now native on CPU); pin the torch path too."""
    inp = _case_inputs(rvo2, torch.float32)
    err, _ = _errors(rvo2, reference(**inp))
    assert err.max() == 0.0
    inp64 = _case_inputs(rvo2, torch.float64)
    diff = (reference(**inp64) - native(**inp64)).norm(dim=-1)
    assert (diff > 1e-9).double().mean() < 0.005


def test_padding_and_batching_match_per_case(rvo2):
    batched = native(**_case_inputs(rvo2, torch.float64))
    for s in range(0, len(rvo2["n"]), 7):
        n = int(rvo2["n"][s])
        torch.testing.assert_close(native(**_single_case(rvo2, s)), batched[s, :n], rtol=0,
                                   atol=0)
        assert torch.all(batched[s, n:] == 0)


# --- against the torch backend ------------------------------------------------------------------


def test_equals_torch_backend_on_crossings():
    st = crossing(256, 20, seed=0)
    err = (native(**st, **KW) - reference(**st, **KW)).norm(dim=-1)
    # Measured (512 envs): 0.04% of agents over 1e-9, max 2.4e-8 (torch's float64 square root is
    # x * rsqrt(x), 1 ulp off at times; the C++ one is correctly rounded).
    assert (err > 1e-9).double().mean() < 0.005
    assert err.max() < 1e-5
    st32 = crossing(256, 20, seed=1, dtype=torch.float32)
    out32 = native(**st32, **KW)
    assert out32.dtype == torch.float32
    # Both backends reproduce RVO2's float arithmetic: identical.
    torch.testing.assert_close(out32, reference(**st32, **KW), rtol=0, atol=0)


def test_masks_match_torch_and_zero_masked():
    st = crossing(64, 20, seed=2, dtype=torch.float32)
    g = torch.Generator().manual_seed(3)
    mask = torch.rand(64, 20, generator=g) < 0.7
    out = native(**st, **KW, mask=mask)
    torch.testing.assert_close(out, reference(**st, **KW, mask=mask), rtol=0, atol=0)
    assert torch.all(out[~mask] == 0)
    # A masked agent is nobody's neighbour: same as removing it.
    b = 5
    keep = mask[b]
    alone = native(*(st[k][b][keep] for k in ("pos", "vel", "pref_vel", "radius", "max_speed")),
                   **KW)
    torch.testing.assert_close(out[b][keep], alone, rtol=0, atol=0)


def test_max_neighbors_cutoff_and_ties():
    st = crossing(48, 20, seed=4, dtype=torch.float32)
    mn = torch.tensor([0, 1, 2, 3, 5, 8, 19, 40] * 6)
    nd = torch.tensor([0.5, 2.0, 3.0, 10.0] * 12)
    kw = dict(neighbor_dist=nd, max_neighbors=mn, time_horizon=5.0, dt=0.25)
    torch.testing.assert_close(native(**st, **kw), reference(**st, **kw), rtol=0, atol=0)
    # Equal distances on a grid: the cut-off falls on ties, broken by index in both backends.
    xy = torch.stack(torch.meshgrid(torch.arange(5.0), torch.arange(4.0), indexing="ij"), -1)
    pos = xy.reshape(1, 20, 2).expand(8, 20, 2).contiguous()
    g = torch.Generator().manual_seed(5)
    vel = torch.randn(8, 20, 2, generator=g)
    pref = torch.randn(8, 20, 2, generator=g)
    radius, speed = torch.full((20,), 0.3), torch.full((20,), 1.5)
    kw = dict(neighbor_dist=10.0, max_neighbors=torch.arange(1, 9), time_horizon=2.0, dt=0.25)
    torch.testing.assert_close(native(pos, vel, pref, radius, speed, **kw),
                               reference(pos, vel, pref, radius, speed, **kw), rtol=0, atol=0)


def test_many_neighbours():
    """More than 64 candidates (RVO2's insertion path and heap scratch) in float64."""
    st = crossing(2, 100, seed=6)
    st["pos"] = st["pos"] * 2.0  # 100 agents in a box: dense but mostly not overlapping
    for mn in (10, 70, 99):
        kw = dict(KW, max_neighbors=mn)
        err = (native(**st, **kw) - reference(**st, **kw)).norm(dim=-1)
        assert (err > 1e-9).double().mean() < 0.01, mn
        assert err.max() < 1e-5, mn


def test_leading_batch_shapes_and_broadcast():
    st = crossing(6, 20, seed=7, dtype=torch.float32)
    nd = torch.tensor([4.0, 5.0, 6.0, 7.0, 8.0, 10.0])
    flat = native(**st, neighbor_dist=nd, max_neighbors=19, time_horizon=5.0, dt=0.25)
    nested = {k: v.reshape(2, 3, *v.shape[1:]) for k, v in st.items()}
    out = native(**nested, neighbor_dist=nd.reshape(2, 3), max_neighbors=19, time_horizon=5.0,
                 dt=torch.full((2, 3), 0.25))
    assert out.shape == (2, 3, 20, 2) and out.dtype == torch.float32
    torch.testing.assert_close(out.reshape(6, 20, 2), flat, rtol=0, atol=0)
    # [N] radius / max speed broadcast over the batch; float64 in, float64 out; no batch dim.
    st64 = crossing(3, 20, seed=8)
    bcast = dict(st64, radius=st64["radius"][0], max_speed=st64["max_speed"][0])
    out64 = native(**bcast, **KW)
    assert out64.dtype == torch.float64
    torch.testing.assert_close(out64, reference(**bcast, **KW), rtol=0, atol=1e-8)
    one = {k: v[0] for k, v in st64.items()}
    assert native(**one, **KW).shape == (20, 2)
    # Degenerate sizes.
    assert native(**{k: v[:0] for k, v in st.items()}, **KW).shape == (0, 20, 2)
    single = native(**{k: v[:, :1] for k, v in st.items()}, **KW)  # one agent: no neighbours
    pref = st["pref_vel"][:, :1]
    speed = st["max_speed"][:, :1, None]
    norm = pref.norm(dim=-1, keepdim=True)
    torch.testing.assert_close(single, torch.where(norm > speed, pref / norm * speed, pref))


def test_threads_do_not_change_results():
    st = crossing(300, 20, seed=9, dtype=torch.float32)
    one = native(**st, **KW)
    torch.set_num_threads(2)
    try:
        two = native(**st, **KW)
    finally:
        torch.set_num_threads(1)
    torch.testing.assert_close(one, two, rtol=0, atol=0)


# --- backend selection ---------------------------------------------------------------------------


def test_backend_selection(monkeypatch):
    calls = []
    real = orca_native.orca_velocities_native

    def spy(*args, **kwargs):
        calls.append(args[0].dtype)
        return real(*args, **kwargs)

    monkeypatch.setattr(orca_native, "orca_velocities_native", spy)
    st = crossing(2, 5, seed=10, dtype=torch.float32)
    auto = orca_velocities(**st, **KW)
    assert calls == [torch.float32]  # "auto" on CPU float tensors: native
    torch.testing.assert_close(auto, reference(**st, **KW), rtol=0, atol=0)
    assert calls == [torch.float32]
    grad = dict(st, vel=st["vel"].clone().requires_grad_())
    orca_velocities(**grad, **KW)
    assert len(calls) == 1  # autograd wanted: torch
    with pytest.raises(ValueError, match="backend"):
        orca_velocities(**st, **KW, backend="rvo2")
    with pytest.raises(TypeError, match="float32 or float64"):
        real(**{k: v.half() for k, v in st.items()}, **KW)


def test_unavailable_native_backend(monkeypatch):
    monkeypatch.setattr(orca_native.EXT, "op", None)
    monkeypatch.setattr(orca_native.EXT, "error", "RuntimeError: no compiler (test)")
    assert not orca_native.native_available()
    st = crossing(2, 5, seed=11)
    with pytest.raises(RuntimeError, match="no compiler"):
        orca_velocities(**st, **KW, backend="native")
    # "auto" falls back to torch.
    torch.testing.assert_close(orca_velocities(**st, **KW), reference(**st, **KW), rtol=0, atol=0)
    # The environment switch is honoured on the first build attempt.
    # The environment switch sets the default backend only.
    monkeypatch.setenv("CROWDRL_ORCA_NATIVE", "0")
    assert orca_native.EXT.default_backend() == "torch"
