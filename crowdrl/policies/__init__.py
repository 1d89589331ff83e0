"""Actor-critic networks (HH Attn, DS-RNN) as TorchRL / TensorDict modules.

See `docs/policies.md`. Entry points: `build_actor_critic`, `policy_mflops`, `policy_env_fields` and
`register_policy` (the `POLICIES` registry).
"""

from .actor_critic import ActorCritic
from .common import (
    ACTION_KEY,
    FEATURES_KEY,
    IS_INIT_KEY,
    LOC_KEY,
    LOG_PROB_KEY,
    RECURRENT_KEY,
    SCALE_KEY,
    SIZE_NAMES,
    VALUE_KEY,
)
from .dsrnn import DSRNNNet, DSRNNSizes
from .heads import DiagNormal
from .hh_attn import HHAttnNet, HHAttnSizes
from .hh_attn_lidar import HHAttnLidarNet
from .registry import (
    POLICIES,
    build_actor_critic,
    policy_any_crowd_size,
    policy_env_fields,
    policy_mflops,
    register_policy,
)

__all__ = [
    "ACTION_KEY",
    "FEATURES_KEY",
    "IS_INIT_KEY",
    "LOC_KEY",
    "LOG_PROB_KEY",
    "POLICIES",
    "RECURRENT_KEY",
    "SCALE_KEY",
    "SIZE_NAMES",
    "VALUE_KEY",
    "ActorCritic",
    "DSRNNNet",
    "DSRNNSizes",
    "DiagNormal",
    "HHAttnLidarNet",
    "HHAttnNet",
    "HHAttnSizes",
    "build_actor_critic",
    "policy_any_crowd_size",
    "policy_env_fields",
    "policy_mflops",
    "register_policy",
]
