"""The native scenario backend (crowdrl/sim/csrc/scenario.cpp) against the torch code.

Draws must be bitwise equal; placements equal up to the last ulp of sin / cos (torch uses SLEEF,
the C++ std::sin / std::cos): a different candidate choice would move a human by metres, so a
1e-4 m tolerance checks that every decision is the same.
"""

from __future__ import annotations

import contextlib

import pytest
import torch

from crowdrl.sim import scenario as S
from crowdrl.sim import scenario_native as sn
from crowdrl.sim.config import SimConfig
from crowdrl.sim.rng import BatchRNG, derive_key

pytestmark = pytest.mark.skipif(not sn.native_available(),
                                reason=f"native scenario backend unavailable: {sn.native_error}")

TOL = 1e-4  # metres


@contextlib.contextmanager
def torch_only():
    """Run the torch code (rng draws included) as with CROWDRL_SCENARIO_NATIVE=0."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CROWDRL_SCENARIO_NATIVE", "0")
        yield


def _rng(b, seed=0, *, counters=False):
    rng = BatchRNG(b)
    rng.seed(torch.arange(b), derive_key(seed, torch.arange(b)))
    if counters:
        rng.counter += torch.arange(b) * 7
    return rng


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_uniform_bitwise_equal(dtype):
    rng = _rng(50, 3, counters=True)
    rng.key[4] = 0xFFFFFFFF
    cases = [
        (None, torch.arange(37)[None, :]),
        (torch.tensor([3, 0, 49, -1, 3]), torch.arange(640)[None, :]),
        (torch.tensor([1, 2]), torch.tensor([[5, 70, 0], [639, 3, 1 << 40]])),
        (torch.arange(50) % 2 == 0, torch.arange(9)),  # a mask and a 1-D elem
    ]
    for idx, elem in cases:
        for slot in (0, 123, S.SLOT_RESPAWN + 63, -1):
            got = rng.uniform_at(idx, elem, slot, dtype)
            with torch_only():
                want = rng.uniform_at(idx, elem, slot, dtype)
            assert got.dtype == dtype and got.shape == want.shape
            assert torch.equal(got, want)
    got = rng.uniform(torch.arange(10, 20), (20, 8, 4), S.SLOT_SPAWN, dtype)
    with torch_only():
        want = rng.uniform(torch.arange(10, 20), (20, 8, 4), S.SLOT_SPAWN, dtype)
    assert torch.equal(got, want)


def _episode(cfg, dtype, b, seed):
    """Robot + spawn, then goal changes and respawns: every stage's results."""
    idx = torch.arange(b)
    rng = _rng(b, seed)
    gen = torch.Generator().manual_seed(seed)
    rp, rg, th = S.sample_robot(rng, idx, cfg, dtype)
    h = S.spawn_humans(rng, idx, cfg, rp, rg, dtype)
    h["human_vel"] = torch.ones_like(h["human_vel"])  # a respawn must zero it
    stages = [{"robot_pos": rp, "robot_goal": rg, "robot_theta": th, **h}]
    state = {k: v.clone() for k, v in stages[0].items()}
    whiches = []
    for mode, p in (("goal", 0.3), ("respawn", 0.2), ("goal", 0.05), ("respawn", 0.05)):
        rng.advance()
        which = torch.rand(b, cfg.num_humans, generator=gen) < p
        S.resample_humans(rng, state, which, cfg, mode=mode)
        stages.append({k: v.clone() for k, v in state.items()})
        whiches.append(which)
    return stages, whiches


CONFIGS = [
    SimConfig(),
    SimConfig(kinematics="unicycle"),
    SimConfig(scenario="square_crossing"),
    SimConfig(scenario="square_crossing", kinematics="unicycle"),
    SimConfig(start_noise="centered", num_humans=12),
    SimConfig(randomize_attributes=False, num_humans=8),
    SimConfig(spawn_clearance=0.5),  # the tgrf / liu_fork reward's d_disc
]


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("cfg", CONFIGS,
                         ids=lambda c: f"{c.scenario}-{c.kinematics}-{c.start_noise}-"
                                       f"{c.effective_spawn_clearance}")
def test_native_matches_torch(cfg, dtype):
    b = 300
    got, which = _episode(cfg, dtype, b, 11)
    with torch_only():
        want, which_t = _episode(cfg, dtype, b, 11)
    for w, wt in zip(which, which_t, strict=True):
        assert torch.equal(w, wt)
    worst = 0.0
    for g, t in zip(got, want, strict=True):
        for k in g:
            assert g[k].dtype == t[k].dtype and g[k].shape == t[k].shape, k
            worst = max(worst, (g[k] - t[k]).abs().max().item())
    assert worst <= TOL, worst
    if cfg.scenario == "square_crossing" and cfg.kinematics == "holonomic":
        for g, t in zip(got, want, strict=True):  # no sin / cos anywhere: bitwise
            for k in g:
                assert torch.equal(g[k], t[k]), k
    # untouched humans keep their bits; touched ones changed
    for before, after, w, mode in zip(got[:-1], got[1:], which, ("goal", "respawn") * 2,
                                      strict=True):
        for k in ("human_pos", "human_goal", "human_vel", "human_radius", "human_v_pref"):
            same = before[k] == after[k]
            same = same.all(-1) if same.dim() == 3 else same
            assert torch.all(same[~w]), k
        moved = (before["human_goal"] != after["human_goal"]).any(-1)
        assert torch.equal(moved, w)
        if mode == "respawn":
            assert torch.all(after["human_vel"][w] == 0)


@pytest.mark.parametrize("scenario, kinematics, clearance", [
    *((s, k, -1.0) for s in ("circle_crossing", "square_crossing")  # "from the reward": 0.25
      for k in ("holonomic", "unicycle")),
    # the tgrf reward's 0.5
    ("circle_crossing", "holonomic", 0.5), ("circle_crossing", "unicycle", 0.5),
    ("square_crossing", "holonomic", 0.5),
])
def test_native_clearance(scenario, kinematics, clearance):
    cfg = SimConfig(scenario=scenario, kinematics=kinematics, spawn_clearance=clearance)
    b = 200
    (h, *_), _ = _episode(cfg, torch.float64, b, 5)
    p, g, r = h["human_pos"], h["human_goal"], h["human_radius"]
    rp, rg = h["robot_pos"], h["robot_goal"]
    pairs = [(p, p), (p, g)] if scenario == "circle_crossing" else [(p, p), (g, g)]
    for i in range(cfg.num_humans):
        for j in range(cfg.num_humans):
            if i == j:
                continue
            lim = r[:, i] + r[:, j] + cfg.effective_spawn_clearance
            for mine, theirs in pairs:
                assert torch.all((mine[:, i] - theirs[:, j]).norm(dim=-1) >= lim - 1e-9)
        lim_r = r[:, i] + cfg.robot_radius + cfg.effective_spawn_clearance
        assert torch.all((p[:, i] - rp).norm(dim=-1) >= lim_r - 1e-9)
        if scenario == "circle_crossing":
            assert torch.all((p[:, i] - rg).norm(dim=-1) >= lim_r - 1e-9)
        else:
            assert torch.all((g[:, i] - rg).norm(dim=-1) >= lim_r - 1e-9)
        if kinematics == "unicycle":
            assert torch.all((p[:, i] - rp).norm(dim=-1) >= cfg.circle_radius / 2 - 1e-9)
    if scenario == "circle_crossing":
        assert torch.equal(g, -p)
    else:
        assert torch.all(torch.sign(p[..., 0]) == -torch.sign(g[..., 0]))
    dist = (rp - rg).norm(dim=-1)
    assert torch.all(dist >= (8.0 if kinematics == "holonomic" else 4.0))


def test_max_rounds_fallback_matches_torch(monkeypatch):
    """A crowd too dense to place: the last round takes the first proposal, as the torch code."""
    monkeypatch.setattr(S, "MAX_ROUNDS", 3)
    cfg = SimConfig(num_humans=30, circle_radius=3.0, human_radius_range=(0.4, 0.5))
    got, _ = _episode(cfg, torch.float64, 40, 2)
    with torch_only():
        want, _ = _episode(cfg, torch.float64, 40, 2)
    for g, t in zip(got, want, strict=True):
        for k in g:
            assert (g[k] - t[k]).abs().max().item() <= TOL, k


@pytest.mark.parametrize("cfg", CONFIGS[:3], ids=lambda c: f"{c.scenario}-{c.kinematics}")
def test_batch_size_independent_and_deterministic(cfg):
    b = 300
    full, _ = _episode(cfg, torch.float32, b, 9)
    again, _ = _episode(cfg, torch.float32, b, 9)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        single, _ = _episode(cfg, torch.float32, b, 9)
    finally:
        torch.set_num_threads(threads)
    for a, c, s in zip(full, again, single, strict=True):
        for k in a:
            assert torch.equal(a[k], c[k]) and torch.equal(a[k], s[k]), k
    # env k alone (its own key) == env k of the batch
    for k in (0, 123, 299):
        key = derive_key(9, torch.tensor([k]))
        rng = BatchRNG(1)
        rng.seed(torch.arange(1), key)
        one = torch.arange(1)
        rp, rg, th = S.sample_robot(rng, one, cfg, torch.float32)
        h = S.spawn_humans(rng, one, cfg, rp, rg, torch.float32)
        alone = {"robot_pos": rp, "robot_goal": rg, "robot_theta": th, **h}
        del alone["human_vel"]  # _episode sets it to ones
        for name, v in alone.items():
            assert torch.equal(v[0], full[0][name][k]), name


def test_sample_attributes_and_robot_match_torch():
    for cfg in (SimConfig(), SimConfig(kinematics="unicycle"),
                SimConfig(randomize_attributes=False)):
        for dtype in (torch.float32, torch.float64):
            rng = _rng(100, 4, counters=True)
            idx = torch.arange(0, 100, 3)
            got = (*S.sample_attributes(rng, idx, cfg, S.SLOT_ATTR, dtype),
                   *S.sample_robot(rng, idx, cfg, dtype))
            with torch_only():
                want = (*S.sample_attributes(rng, idx, cfg, S.SLOT_ATTR, dtype),
                        *S.sample_robot(rng, idx, cfg, dtype))
            assert torch.equal(got[0], want[0]) and torch.equal(got[1], want[1])
            for g, t in zip(got[2:], want[2:], strict=True):
                assert g.dtype == t.dtype and g.shape == t.shape
                if cfg.kinematics == "holonomic":
                    assert torch.equal(g, t)
                else:
                    assert (g - t).abs().max().item() <= TOL


def test_derive_key_bitwise_equal():
    from crowdrl.sim import rng as R

    cases = [(0,), (123, 2, torch.arange(-5, 300)), (torch.tensor([[1], [2]]), torch.arange(3)),
             (1 << 40, torch.tensor(7))]
    for parts in cases:
        got = R.derive_key(*parts)
        with torch_only():
            want = R.derive_key(*parts)
        assert got.dtype == torch.int64 and torch.equal(got, want)
