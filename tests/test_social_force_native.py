"""The native social-force kernel against the torch reference function."""

from __future__ import annotations

import pytest
import torch

from crowdrl.sim.social_force import social_force_velocities
from crowdrl.sim.social_force_native import EXT, native_available

pytestmark = pytest.mark.skipif(not native_available(),
                                reason=f"native social force unavailable: {EXT.error}")


def _case(b: int, n: int, dtype: torch.dtype, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    pos = torch.rand(b, n, 2, generator=g, dtype=dtype) * 12 - 6
    vel = torch.randn(b, n, 2, generator=g, dtype=dtype) * 0.5
    goal = torch.rand(b, n, 2, generator=g, dtype=dtype) * 12 - 6
    radius = torch.rand(b, n, generator=g, dtype=dtype) * 0.2 + 0.3
    v_pref = torch.rand(b, n, generator=g, dtype=dtype) + 0.5
    mask = torch.rand(b, n, generator=g) < 0.8
    active = torch.rand(b, n, generator=g) < 0.8
    return pos, vel, goal, radius, v_pref, mask, active


@pytest.mark.parametrize("dtype,tol", [(torch.float32, 2e-6), (torch.float64, 1e-13)])
@pytest.mark.parametrize("masked", [False, True])
def test_native_matches_torch(dtype, tol, masked):
    pos, vel, goal, radius, v_pref, mask, active = _case(64, 21, dtype)
    kw = dict(A=2.0, B=1.0, KI=1.0, dt=0.25)
    if masked:
        kw.update(mask=mask, active=active)
    ref = social_force_velocities(pos, vel, goal, radius, v_pref, backend="torch", **kw)
    nat = social_force_velocities(pos, vel, goal, radius, v_pref, backend="native", **kw)
    assert nat.dtype == dtype and nat.shape == ref.shape
    assert (nat - ref).abs().max().item() <= tol
    if masked:
        assert (nat[~mask] == 0).all()
        keep = mask & ~active
        assert torch.equal(nat[keep], vel[keep])


def test_auto_uses_native_and_other_parameters():
    pos, vel, goal, radius, v_pref, _, _ = _case(3, 5, torch.float32, seed=1)
    kw = dict(A=1.3, B=0.7, KI=2.0, dt=0.1)
    ref = social_force_velocities(pos, vel, goal, radius, v_pref, backend="torch", **kw)
    auto = social_force_velocities(pos, vel, goal, radius, v_pref, **kw)
    assert torch.allclose(auto, ref, atol=2e-6, rtol=0)
    # unbatched [N, 2] inputs work too
    one = social_force_velocities(pos[0], vel[0], goal[0], radius[0], v_pref[0],
                                  backend="native", **kw)
    assert torch.allclose(one, ref[0], atol=2e-6, rtol=0)


def test_bad_backend_is_rejected():
    pos, vel, goal, radius, v_pref, _, _ = _case(1, 2, torch.float32)
    with pytest.raises(ValueError, match="backend"):
        social_force_velocities(pos, vel, goal, radius, v_pref, backend="cuda")


def test_native_op_names_a_bad_argument():
    pos, vel, goal, radius, v_pref, mask, active = _case(2, 3, torch.float32)
    op = EXT.require()
    with pytest.raises(RuntimeError, match="radius has dtype"):
        op(pos, vel, goal, radius.double(), v_pref, mask, active, 2.0, 1.0, 1.0, 0.25)
    with pytest.raises(RuntimeError, match="mask has shape"):
        op(pos, vel, goal, radius, v_pref, mask[:, :2].contiguous(), active, 2.0, 1.0, 1.0, 0.25)
