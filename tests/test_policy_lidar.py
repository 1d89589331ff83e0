"""The lidar branch of HH Attn (``hh_attn_lidar``): what it adds to HH Attn and nothing else."""

from __future__ import annotations

import pytest
import torch
from test_policies import make_obs, run, step_through

from crowdrl.experiment import RunSpec, make_actor_critic
from crowdrl.methods import get_method
from crowdrl.policies import build_actor_critic, policy_env_fields, policy_mflops

N, R = 6, 16


@pytest.fixture(autouse=True, scope="module")
def _single_thread(one_thread):
    yield


def with_scan(td, seed: int = 3):
    g = torch.Generator().manual_seed(seed)
    td["lidar"] = torch.rand(*td.batch_size, R, generator=g)
    return td


def test_hh_attn_part_is_hh_attn() -> None:
    """Same seed: the HH Attn trunk's parameters are created first and equal ``hh_attn``'s; with the
    lidar embedding switched off and the merge passing the robot embedding through, the
    outputs are HH Attn's exactly."""
    torch.manual_seed(0)
    ref = build_actor_critic("hh_attn", size="small", num_humans=N)
    torch.manual_seed(0)
    lid = build_actor_critic("hh_attn_lidar", size="small", num_humans=N, lidar_rays=R)
    ref_sd, lid_sd = ref.state_dict(), lid.state_dict()
    extra = set(lid_sd) - set(ref_sd)
    assert extra and all("lidar_encoder" in k or "robot_merge" in k for k in extra)
    trunk = [k for k in ref_sd if k.startswith("trunk.")]
    assert len(trunk) > 20
    for k in trunk:  # created before the lidar layers: the same draws
        torch.testing.assert_close(lid_sd[k], ref_sd[k], rtol=0, atol=0, msg=k)
    lid.load_state_dict({**lid_sd, **ref_sd})  # the heads come after the lidar layers' draws
    net = next(m for m in lid.modules() if hasattr(m, "robot_merge"))
    d = net.sizes.robot_embed
    with torch.no_grad():
        merge = net.robot_merge[0]
        merge.weight.zero_()
        merge.weight[:, :d] = torch.eye(d)  # robot embedding (already >= 0 after its ReLU)
        merge.bias.zero_()
    td = with_scan(make_obs((5,), n=N))
    a, b = run(ref, td.clone()), run(lid, td.clone())
    torch.testing.assert_close(b["loc"], a["loc"], rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(b["state_value"], a["state_value"], rtol=1e-6, atol=1e-6)


def test_output_depends_on_the_scan_and_sequence_mode_matches_steps() -> None:
    torch.manual_seed(1)
    ac = build_actor_critic("hh_attn_lidar", size="small", num_humans=N, lidar_rays=R)
    td = with_scan(make_obs((4,), n=N))
    near = td.clone()
    near["lidar"] = torch.full((4, R), 0.05)
    assert not torch.allclose(run(ac, td.clone())["loc"], run(ac, near)["loc"])
    # sequence mode (the PPO update) = single steps (the rollout), as for HH Attn
    B, T = 2, 5
    seq = with_scan(make_obs((B, T), n=N, seed=2))
    locs, _, _ = step_through(ac, seq, {k: torch.zeros(B, *s) for k, s in ac.state_shapes.items()})
    for k, s in ac.state_shapes.items():
        seq["recurrent_state", k] = torch.zeros(B, T, *s)
    torch.testing.assert_close(run(ac, seq)["loc"], locs, atol=2e-5, rtol=1e-4)


def test_bad_sizes_are_one_line_errors() -> None:
    with pytest.raises(ValueError, match="lidar_rays must be >= 1"):
        build_actor_critic("hh_attn_lidar", size="small", num_humans=N, lidar_rays=0)
    ac = build_actor_critic("hh_attn_lidar", size="small", num_humans=N, lidar_rays=R)
    td = make_obs((2,), n=N)
    td["lidar"] = torch.rand(2, R + 1)
    with pytest.raises(ValueError, match="has 17 rays"):
        run(ac, td)


def test_registry_and_cost() -> None:
    assert policy_env_fields("hh_attn_lidar") == ("lidar_rays",)
    assert policy_env_fields("hh_attn") == ()
    assert get_method("constvel_lidar").policy == "hh_attn_lidar"
    s = 64  # small robot_embed: the encoder R -> 128 -> 64 and the merge 128 -> 64
    extra = 2 * (32 * 2 * s + 2 * s * s + 2 * s * s) / 1e6
    assert policy_mflops("hh_attn_lidar", "small", 20, 12) == pytest.approx(
        policy_mflops("hh_attn", "small", 20, 12) + extra)


def test_run_factory_passes_the_env_rays() -> None:
    """`make_actor_critic` sizes the branch from the run's ``env.lidar_rays``."""
    spec = RunSpec(method="constvel_lidar", env_overrides={"lidar_rays": 24, "num_humans": N})
    ac = make_actor_critic(spec, "small")
    net = next(m for m in ac.modules() if hasattr(m, "lidar_rays"))
    assert net.lidar_rays == 24
