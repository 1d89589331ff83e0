"""The device-generic training path on ``CROWDRL_TEST_DEVICE`` (default ``cpu``).

`benchmarks/cuda_check.sh` runs this module with ``CROWDRL_TEST_DEVICE=cuda``: the simulator
step, the predictors, the rollout / PPO update and a short training run, with every tensor on
that device (no CPU-only kernel or hidden host copy in the hot path). On the CPU it runs in the
ordinary suite.
"""

import os

import pytest
import torch

from crowdrl.train import (
    EpisodeStats,
    RunSpec,
    make_actor_critic,
    make_env,
    make_optimizer,
    ppo_update,
    preset,
    rollout,
    train,
    with_recurrent_state,
)

DEVICE = os.environ.get("CROWDRL_TEST_DEVICE", "cpu")
if DEVICE.startswith("cuda") and not torch.cuda.is_available():
    pytest.skip(f"CROWDRL_TEST_DEVICE={DEVICE} but no CUDA device", allow_module_level=True)


def _spec(method: str, humans: str = "orca") -> RunSpec:
    return RunSpec(method=method, humans=humans, seed=1, device=DEVICE,
                   env_overrides={"num_humans": 6, "time_limit": 5.0})


def _on_device(td) -> bool:
    dev = torch.device(DEVICE)
    return all(v.device.type == dev.type for v in td.values(include_nested=True,
                                                            leaves_only=True))


@pytest.mark.parametrize("method,humans", [("constvel", "orca"), ("gst", "sf"),
                                           ("dsrnn", "orca"), ("truth", "sf")])
def test_rollout_and_update_on_device(method, humans):
    """A rollout with resets and one PPO update: every tensor stays on the device, the losses
    are finite and the parameters move."""
    spec = _spec(method, humans)
    cfg = preset("smoke", num_envs=4, rollout_len=20, epochs=1, minibatches=2)
    torch.manual_seed(0)
    env = make_env(spec, cfg.num_envs)
    ac = make_actor_critic(spec, cfg.net_size)
    wrapped = with_recurrent_state(env, ac)
    env.set_seed(spec.seed)
    stats = EpisodeStats(cfg.num_envs, env.reward_fn.term_names, torch.device(DEVICE))
    batch, td, _ = rollout(wrapped, ac, wrapped.reset(), cfg, stats)
    stats.flush()
    assert batch.batch_size == (cfg.num_envs, cfg.rollout_len)
    assert _on_device(batch) and _on_device(td)
    assert bool(batch["next", "done"].any())  # the 5 s limit ends episodes: resets happened
    params = list(ac.parameters())
    before = [p.detach().clone() for p in params]
    losses, _ = ppo_update(batch, ac, make_optimizer(params, cfg), params, cfg)
    assert all(torch.isfinite(torch.tensor(v)) for v in losses.values())
    assert any(not torch.equal(a, p.detach()) for a, p in zip(before, params, strict=True))


def test_training_run_on_device(tmp_path):
    res = train(_spec("constvel"), preset("smoke"), tmp_path / "run")
    assert res.updates == preset("smoke").num_updates
    assert next(res.model.parameters()).device.type == torch.device(DEVICE).type
