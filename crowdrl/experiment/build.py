"""The factories of a run's parts: its environment and its actor-critic, both from the spec
(`crowdrl.experiment.spec.RunSpec`) alone. Training (`crowdrl.train`), evaluation, inference
(`crowdrl.policy`) and the command lines build a run's parts here, so loading a policy does not
import the PPO module.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from torchrl.envs import TransformedEnv

from crowdrl.envs import CrowdNavEnv
from crowdrl.experiment.spec import RunSpec


def env_kwargs(spec: RunSpec, *, phase: str = "train", compute_intrusion: bool = False,
               predictor: Any = None) -> dict[str, Any]:
    """`CrowdNavEnv` keyword arguments of a run (all but ``num_envs``): its resolved simulator
    config, reward config and predictor (``predictor``: another one, e.g. a built module)."""
    r = spec.resolved
    options = asdict(r.options) if predictor is None and r.options is not None else None
    return dict(
        humans=spec.humans, kinematics=spec.kinematics, device=spec.device,
        seed=spec.seed, predictor=predictor if predictor is not None else r.method.predictor,
        predictor_options=options, reward=r.reward, phase=phase,
        compute_intrusion=compute_intrusion, config=r.sim)


def make_env(spec: RunSpec, num_envs: int, *, phase: str = "train",
             compute_intrusion: bool = False, predictor: Any = None) -> CrowdNavEnv:
    """The environment of a run (``phase="test"`` for evaluation)."""
    return CrowdNavEnv(num_envs, **env_kwargs(spec, phase=phase,
                                              compute_intrusion=compute_intrusion,
                                              predictor=predictor))


def observation_layout(spec: RunSpec) -> tuple[int, int]:
    """``(N humans, edge dim)`` of a run's ``spatial_edges`` from its spec alone (no env, no
    predictor built): the edge dim is ``2 (K + 1)``, K the method's predictor horizon."""
    from crowdrl.predict.base import predictor_horizon

    r = spec.resolved
    return int(r.sim.num_humans), 2 * (predictor_horizon(r.method.predictor) + 1)


def make_actor_critic(spec: RunSpec, net_size: str, device: str | None = None):
    """The run's actor-critic (untrained), sized from its spec (`observation_layout`, and the
    env fields its policy declares, `crowdrl.policies.policy_env_fields`)."""
    from crowdrl.policies import build_actor_critic, policy_env_fields

    num_humans, edge_dim = observation_layout(spec)
    policy = spec.resolved.method.policy
    fields = policy_env_fields(policy)
    cfg = spec.resolved.sim
    for f in fields:
        if not hasattr(cfg, f):
            raise ValueError(f"policy {policy!r} reads env.{f}, which SimConfig does not have")
    return build_actor_critic(policy, size=net_size, num_humans=num_humans, edge_dim=edge_dim,
                              device=device or spec.device,
                              **{f: getattr(cfg, f) for f in fields})


def with_recurrent_state(env: CrowdNavEnv, ac) -> TransformedEnv:
    """``env`` with the policy's hidden state declared in its specs (a ``TensorDictPrimer``).

    TorchRL's ``step_mdp`` (inside ``step_and_maybe_reset``) keeps only spec'd keys, so this is
    what carries ``("next", "recurrent_state")`` to the next step; the primer zero-fills it at
    reset (the policy also resets it where ``is_init``). Without it the rollout would be
    memoryless and inconsistent with the sequence-mode PPO update.
    """
    return TransformedEnv(env, ac.make_primer())
