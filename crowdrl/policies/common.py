"""Shared pieces of the actor-critics: the TensorDict keys, inits and cost helpers, the network
base class `TrunkBase` and its TensorDict trunk `RecurrentTrunk`. Beside it: the GRU with resets
(`crowdrl.policies.gru`), the heads (`crowdrl.policies.heads`), `ActorCritic`
(`crowdrl.policies.actor_critic`) and the registry (`crowdrl.policies.registry`).

The networks (`hh_attn.HHAttnNet`, `dsrnn.DSRNNNet`) are plain `nn.Module` "bases" that map
time-major-free tensors ``[M, T, ...]`` plus a hidden state at ``t = 0`` to features
``[M, T, F]`` and the hidden states after every step. `RecurrentTrunk` adapts a base to
TensorDicts the TorchRL way (state under ``("recurrent_state", name)``, the new state written to
``("next", "recurrent_state", name)``), and `ActorCritic` puts a Gaussian actor head and a value
head on one shared trunk, as the reference does (one base, two heads).

Modes, chosen from the TensorDict batch shape:

* ``[B]`` (or ``[]``): one step per env (rollouts, evaluation);
* ``[*L, T]`` (two or more batch dims): whole sequences, time last (PPO minibatches); the stored
  state at ``t = 0`` is used and the state is reset where ``is_init[..., t]``.

The shared trunk runs once per minibatch in `torchrl.objectives.ClipPPOLoss`: the actor stores the
trunk features in the loss' TensorDict under `FEATURES_KEY`, and the critic re-uses them when they
are the very tensor the trunk produced last, with the same parameters (same objects and
versions), and still attached to the graph when grad is on. Otherwise it runs the trunk again.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    TensorDictModuleBase,
)
from torch import Tensor, nn

RECURRENT_KEY = "recurrent_state"
FEATURES_KEY = "trunk_features"
LOC_KEY, SCALE_KEY = "loc", "scale"
ACTION_KEY = "action"
LOG_PROB_KEY = "action_log_prob"  # torchrl 0.15 / tensordict 0.15 default (no lp aggregation)
VALUE_KEY = "state_value"
IS_INIT_KEY = "is_init"

SIZE_NAMES = ("paper", "small")


# ----------------------------------------------------------------------------------------------
# init helpers
# ----------------------------------------------------------------------------------------------
def init_(module: nn.Linear, gain: float = math.sqrt(2.0)) -> nn.Linear:
    """Orthogonal weight with `gain`, zero bias (the reference's ``init_``)."""
    nn.init.orthogonal_(module.weight, gain=gain)
    if module.bias is not None:
        nn.init.zeros_(module.bias)
    return module


def tanh_mlp(in_dim: int, hidden: int) -> nn.Sequential:
    """The reference actor/critic trunk: two orthogonal(√2) Linear layers with Tanh."""
    return nn.Sequential(
        init_(nn.Linear(in_dim, hidden)), nn.Tanh(), init_(nn.Linear(hidden, hidden)), nn.Tanh()
    )


def linear_macs(in_dim: int, out_dim: int) -> int:
    """Multiply-adds of one Linear layer per row (FLOPs are twice this)."""
    return in_dim * out_dim


def gru_macs(in_dim: int, hidden: int) -> int:
    """Multiply-adds of one GRU step per row (input and hidden projections)."""
    return 3 * hidden * (in_dim + hidden)


def head_macs(in_dim: int, hidden: int, action_dim: int = 2) -> int:
    """Actor MLP + mean layer + critic MLP + value layer, per env step."""
    mlp = linear_macs(in_dim, hidden) + linear_macs(hidden, hidden)
    return 2 * mlp + hidden * action_dim + hidden


# ----------------------------------------------------------------------------------------------
# the trunk
# ----------------------------------------------------------------------------------------------
def reads_layout(want: tuple[int, ...], got: tuple[int, ...], any_crowd_size: bool) -> bool:
    """Whether a net sized for the spatial edges ``want`` = (humans, columns) reads ``got``: the
    same layout, or the same columns for a net that runs on any crowd size
    (`TrunkBase.any_crowd_size`)."""
    return tuple(got) == tuple(want) or (any_crowd_size and got[1] == want[1])


class TrunkBase(nn.Module):
    """Interface of a recurrent actor-critic base (the part shared by actor and critic).

    Subclasses set `obs_keys` (root TensorDict keys they read), `state_shapes` (hidden-state name
    -> per-env shape), `feature_dim` and, if true, `any_crowd_size`, and implement `forward`.
    """

    obs_keys: tuple[str, ...] = ()
    state_shapes: dict[str, tuple[int, ...]] = {}
    feature_dim: int = 0
    # True when neither the parameters nor the state depend on the number of spatial-edge rows
    # N, so the trained net runs on another crowd size (HH Attn: attention over any N)
    any_crowd_size: bool = False

    def forward(
        self, obs: Mapping[str, Tensor], state: Mapping[str, Tensor], is_init: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Map obs ``[M, T, ...]``, state at t=0 ``[M, ...]``, is_init ``[M, T]`` to
        (features ``[M, T, F]``, hidden states after every step ``{name: [M, T, ...]}``)."""
        raise NotImplementedError


def _split_batch(batch_size: torch.Size) -> tuple[int, int, bool]:
    """(rows M, time T, sequence?) for a TensorDict batch size (see the module docstring)."""
    if len(batch_size) <= 1:
        return max(int(batch_size.numel()), 1), 1, False
    return int(math.prod(batch_size[:-1])), int(batch_size[-1]), True


class RecurrentTrunk(TensorDictModuleBase):
    """TensorDict adapter of a `TrunkBase`: reads obs + state, writes features + next state.

    Single-step mode (batch ``[B]``): reads ``("recurrent_state", k)`` (zeros if missing), resets
    it where ``is_init``, writes ``FEATURES_KEY`` ``[B, F]`` and ``("next", "recurrent_state", k)``.
    Sequence mode (batch ``[*L, T]``): uses ``("recurrent_state", k)[..., 0, ...]`` as the state
    before the sequence, resets at every ``is_init[..., t]``, writes features ``[*L, T, F]`` and the
    state after every step under ``("next", "recurrent_state", k)`` ``[*L, T, ...]``.
    """

    def __init__(self, base: TrunkBase) -> None:
        super().__init__()
        self.base = base
        self.state_keys = [(RECURRENT_KEY, k) for k in base.state_shapes]
        self.in_keys = [*base.obs_keys, IS_INIT_KEY, *self.state_keys]
        self.out_keys = [FEATURES_KEY, *[("next", *k) for k in self.state_keys]]
        self._cache: tuple[Any, tuple] | None = None

    def __getstate__(self) -> dict:
        state = dict(super().__getstate__())
        state["_cache"] = None  # weakrefs do not pickle
        return state

    def _param_key(self) -> tuple:
        return tuple((id(p), p._version) for p in self.base.parameters())

    def has_fresh_features(self, td: TensorDictBase) -> bool:
        """True if `td` holds the features this trunk just computed with its current params."""
        feats = td.get(FEATURES_KEY, None)
        if feats is None or self._cache is None:
            return False
        ref, key = self._cache
        if ref() is not feats or key != self._param_key():
            return False
        if torch.is_grad_enabled() and not feats.requires_grad:
            return not any(p.requires_grad for p in self.base.parameters())
        return True

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        bs = td.batch_size
        M, T, seq = _split_batch(bs)
        nb = len(bs)
        obs = {}
        for k in self.base.obs_keys:
            v = td.get(k)
            obs[k] = v.reshape(M, T, *v.shape[nb:])
        ref = obs[self.base.obs_keys[0]]
        is_init = td.get(IS_INIT_KEY, None)
        if is_init is None:
            is_init = torch.zeros(M, T, dtype=torch.bool, device=ref.device)
        else:
            is_init = is_init.reshape(M, T)
        state = {}
        for name, shape in self.base.state_shapes.items():
            h = td.get((RECURRENT_KEY, name), None)
            if h is None:
                h = torch.zeros(M, *shape, dtype=ref.dtype, device=ref.device)
            elif seq:
                h = h.reshape(M, T, *shape)[:, 0]
            else:
                h = h.reshape(M, *shape)
            state[name] = h
        feats, states = self.base(obs, state, is_init)
        feats = feats.reshape(*bs, feats.shape[-1])
        td.set(FEATURES_KEY, feats)
        for name, shape in self.base.state_shapes.items():
            h = states[name] if seq else states[name][:, -1]
            td.set(("next", RECURRENT_KEY, name), h.reshape(*bs, *shape))
        self._cache = (weakref.ref(feats), self._param_key())
        return td
