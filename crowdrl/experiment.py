"""The experiment layer: what a run is (`RunSpec`) and how its parts are built.

Training (`crowdrl.train`, PPO only), evaluation, inference (`crowdrl.policy`) and the command
lines build a run's environment and actor-critic here, so loading a policy does not import the
PPO module.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.envs import TransformedEnv

from crowdrl.envs import CrowdNavEnv
from crowdrl.methods import Method, get_method


@dataclass
class RunSpec:
    """What is trained: method, human model, reward preset and environment options."""

    method: str = "constvel"
    humans: str = "orca"
    reward: str = "tgrf"
    seed: int = 0
    device: str = "cpu"
    kinematics: str = "holonomic"
    env_overrides: dict[str, Any] | None = None
    reward_overrides: dict[str, Any] | None = None
    method_options: dict[str, Any] | None = None  # crowdrl.methods.method_options (None: defaults)
    plugins: list[str] | None = None  # modules registering the run's own terms / models / ...

    def __post_init__(self) -> None:
        import_plugins(self.plugins or ())  # a spec read back in another process needs them too

    def identity(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("device")
        return d


# RunSpec / reward fields added after runs were saved, with the value those runs behaved as
# (a checkpoint's spec without one compares as having it)
ADDED_SPEC_FIELDS: dict[str, Any] = {"reward_overrides.extra_terms": [],
                                     "reward_overrides.term_params": {}}


def with_added_spec_fields(spec: dict[str, Any]) -> dict[str, Any]:
    """A saved spec record with the `ADDED_SPEC_FIELDS` it lacks filled in (a copy)."""
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in spec.items()}
    for dotted, value in ADDED_SPEC_FIELDS.items():
        parent, leaf = dotted.split(".")
        if isinstance(out.get(parent), dict):
            out[parent].setdefault(leaf, value)
    return out


def import_plugins(names: Any) -> None:
    """Import the modules ``names`` (a run's ``plugins``: they register its own reward terms,
    human models, predictors, methods or policies); ValueError naming the one that fails."""
    for name in names:
        try:
            importlib.import_module(name)
        except Exception as e:  # noqa: BLE001 - any failure of a user module, named in one line
            raise ValueError(f"plugins: cannot import {name!r} ({type(e).__name__}: {e}); "
                             "is its folder on PYTHONPATH?") from None


def env_kwargs(spec: RunSpec, *, phase: str = "train", compute_intrusion: bool = False,
               predictor: Any = None) -> dict[str, Any]:
    """`CrowdNavEnv` keyword arguments of a run (all but ``num_envs``)."""
    from crowdrl.rewards import PRESETS, RewardConfig, get_preset

    method = get_method(spec.method)
    if spec.reward in PRESETS:
        reward = get_preset(spec.reward, **(spec.reward_overrides or {}))
    else:  # a reward config of the run's own (Hydra gives every field)
        try:
            reward = RewardConfig(**(spec.reward_overrides or {})).validate()
        except TypeError as e:
            raise ValueError(f"reward {spec.reward!r} is not a preset and its fields are not "
                             f"RewardConfig's: {e}") from None
    return dict(
        humans=spec.humans, kinematics=spec.kinematics, device=spec.device,
        seed=spec.seed, predictor=predictor if predictor is not None else method.predictor,
        predictor_options=(predictor_options(method, spec.method_options or {})
                           if predictor is None else None),
        reward=reward, phase=phase, compute_intrusion=compute_intrusion,
        **(spec.env_overrides or {}))


def make_env(spec: RunSpec, num_envs: int, *, phase: str = "train",
             compute_intrusion: bool = False, predictor: Any = None) -> CrowdNavEnv:
    """The environment of a run (``phase="test"`` for evaluation)."""
    return CrowdNavEnv(num_envs, **env_kwargs(spec, phase=phase,
                                              compute_intrusion=compute_intrusion,
                                              predictor=predictor))


def predictor_options(method: Method, options: dict[str, Any]) -> dict[str, Any]:
    """``make_predictor`` keyword arguments of a method's options (reference defaults)."""
    from crowdrl.methods import GST_WEIGHTS, VELOCITY_RULES

    if method.predictor == "const_vel":
        return {"velocity": options.get("velocity", VELOCITY_RULES[0])}
    if method.predictor == "gst":
        from crowdrl.predict.gst_predictor import gst_weights_path

        return {"weights": str(gst_weights_path(options.get("gst_weights", GST_WEIGHTS[0])))}
    return {}


def observation_layout(spec: RunSpec) -> tuple[int, int]:
    """``(N humans, edge dim)`` of a run's ``spatial_edges`` from its spec alone (no env, no
    predictor built): the edge dim is ``2 (K + 1)``, K the method's predictor horizon."""
    from crowdrl.predict.base import predictor_horizon

    cfg = sim_config(spec)
    return int(cfg.num_humans), 2 * (predictor_horizon(get_method(spec.method).predictor) + 1)


def sim_config(spec: RunSpec):
    """The run's `SimConfig` from its spec alone (no env built)."""
    from crowdrl.sim.config import SimConfig

    return SimConfig().replace(human_model=spec.humans, kinematics=spec.kinematics,
                               **(spec.env_overrides or {}))


def make_actor_critic(spec: RunSpec, net_size: str, device: str | None = None):
    """The run's actor-critic (untrained), sized from its spec (`observation_layout`, and the
    env fields its policy declares, `crowdrl.policies.policy_env_fields`)."""
    from crowdrl.policies import build_actor_critic, policy_env_fields

    num_humans, edge_dim = observation_layout(spec)
    policy = get_method(spec.method).policy
    fields = policy_env_fields(policy)
    cfg = sim_config(spec) if fields else None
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


def learning_curve_point(spec: RunSpec, cfg: Any, ac, update: int, frames: int,
                         episodes: int) -> dict[str, Any]:
    """The trainer's default evaluation hook: the current policy (mean actions) on
    ``cfg.eval_cases`` test cases from ``cfg.eval_case_offset`` on (``cfg``: a
    `crowdrl.train.TrainConfig`); the torch RNG and the module's mode are left as they were."""
    from crowdrl.evaluate import evaluate

    def policy(td: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return ac.act(td, deterministic=True)

    was_training = ac.training
    ac.eval()
    rng = torch.get_rng_state()
    res = evaluate(policy, lambda n: make_env(spec, n, phase="test",
                                              compute_intrusion=cfg.eval_intrusion),
                   num_cases=cfg.eval_cases, batch_size=min(cfg.eval_batch, cfg.eval_cases),
                   case_offset=cfg.eval_case_offset, device=spec.device, progress=False)
    torch.set_rng_state(rng)
    ac.train(was_training)
    s = res.summary
    return {"update": update, "frames": frames, "episodes": episodes,
            **{k: s[k] for k in ("SR", "CR", "TR", "NT", "PL", "ITR", "SD")
               if k in s and (cfg.eval_intrusion or k not in ("ITR", "SD"))}}
