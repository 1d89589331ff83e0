"""The actor-critic's heads: the diagonal Gaussian (`DiagNormal`, the reference's
``FixedNormal``), the actor and value MLPs, and the critic as a TensorDict module that re-uses
the trunk features the actor computed (`CriticModule`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    TensorDictModuleBase,
)
from torch import Tensor, nn
from torch import distributions as D

from crowdrl.policies.common import FEATURES_KEY, VALUE_KEY, RecurrentTrunk, init_, tanh_mlp


class DiagNormal(D.Independent):
    """Diagonal Gaussian with the log-prob summed over the action dims (reference `FixedNormal`).

    `has_rsample` is False so sampled actions never carry a graph (ClipPPOLoss refuses those);
    the deterministic sample is the mean.
    """

    has_rsample = False

    def __init__(self, loc: Tensor, scale: Tensor) -> None:
        super().__init__(D.Normal(loc, scale, validate_args=False), 1, validate_args=False)

    @property
    def deterministic_sample(self) -> Tensor:
        return self.base_dist.loc


class ActorHead(nn.Module):
    """Actor MLP + `DiagGaussian`: mean Linear (orthogonal, gain 1), state-independent log-std.

    The log-std is a learned vector initialised to 0 (std 1), as the reference's `AddBias`.
    No tanh squashing: the env clips the action.
    """

    def __init__(self, in_dim: int, hidden: int, action_dim: int = 2) -> None:
        super().__init__()
        self.actor = tanh_mlp(in_dim, hidden)
        self.dist_mean = init_(nn.Linear(hidden, action_dim), gain=1.0)
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        loc = self.dist_mean(self.actor(features))
        return loc, self.log_std.exp().expand_as(loc)


class CriticHead(nn.Module):
    """Critic MLP + Linear(hidden, 1), orthogonal √2."""

    def __init__(self, in_dim: int, hidden: int) -> None:
        super().__init__()
        self.critic = tanh_mlp(in_dim, hidden)
        self.critic_linear = init_(nn.Linear(hidden, 1))

    def forward(self, features: Tensor) -> Tensor:
        return self.critic_linear(self.critic(features))


class CriticModule(TensorDictModuleBase):
    """Value network on the shared trunk; skips the trunk when the actor just ran it on `td`."""

    def __init__(self, trunk: RecurrentTrunk, head: CriticHead) -> None:
        super().__init__()
        self.trunk = trunk
        self.head = head
        self.in_keys = list(trunk.in_keys)
        self.out_keys = [VALUE_KEY, *trunk.out_keys]

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        if not self.trunk.has_fresh_features(td):
            self.trunk(td)
        td.set(VALUE_KEY, self.head(td.get(FEATURES_KEY)))
        return td
