"""Actor-critic networks (HH Attn, DS-RNN) as TorchRL / TensorDict modules.

See `docs/policies.md`. Entry points: `build_actor_critic`, `policy_mflops`, and
`register_policy` (the `POLICIES` registry).
"""

from .common import (
    ACTION_KEY,
    FEATURES_KEY,
    IS_INIT_KEY,
    LOC_KEY,
    LOG_PROB_KEY,
    POLICIES,
    RECURRENT_KEY,
    SCALE_KEY,
    SIZE_NAMES,
    VALUE_KEY,
    ActorCritic,
    DiagNormal,
    build_actor_critic,
    policy_mflops,
    register_policy,
)
from .dsrnn import DSRNNNet, DSRNNSizes
from .hh_attn import HHAttnNet, HHAttnSizes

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
    "HHAttnNet",
    "HHAttnSizes",
    "build_actor_critic",
    "policy_mflops",
    "register_policy",
]
