"""`ActorCritic`: one recurrent trunk shared by a Gaussian actor head and a value head, as the
reference does (one base, two heads), as TorchRL modules."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    InteractionType,
    TensorDictModule,
    TensorDictSequential,
)
from torch import Tensor, nn

from crowdrl.policies.common import (
    ACTION_KEY,
    FEATURES_KEY,
    LOC_KEY,
    LOG_PROB_KEY,
    RECURRENT_KEY,
    SCALE_KEY,
    VALUE_KEY,
    RecurrentTrunk,
    TrunkBase,
)
from crowdrl.policies.heads import ActorHead, CriticHead, CriticModule, DiagNormal


class ActorCritic(nn.Module):
    """One recurrent trunk, a Gaussian actor head and a value head.

    Attributes:
        actor: `torchrl.modules.ProbabilisticActor` writing ``loc``, ``scale``, ``action`` [.., 2],
            ``action_log_prob`` [..], `FEATURES_KEY` and ``("next", "recurrent_state", *)``.
        critic: TensorDict module writing ``state_value`` [.., 1] (and the same trunk outputs).

    Both can be passed to `torchrl.objectives.ClipPPOLoss` as they are; the state dict holds
    ``trunk.*``, ``actor_head.*`` and ``critic_head.*`` once each.
    """

    def __init__(self, base: TrunkBase, head_hidden: int, action_dim: int = 2) -> None:
        super().__init__()
        from torchrl.modules import ProbabilisticActor

        self.trunk = RecurrentTrunk(base)
        self.actor_head = ActorHead(base.feature_dim, head_hidden, action_dim)
        self.critic_head = CriticHead(base.feature_dim, head_hidden)
        head = TensorDictModule(
            self.actor_head, in_keys=[FEATURES_KEY], out_keys=[LOC_KEY, SCALE_KEY]
        )
        actor = ProbabilisticActor(
            TensorDictSequential(self.trunk, head),
            in_keys=[LOC_KEY, SCALE_KEY],
            out_keys=[ACTION_KEY],
            distribution_class=DiagNormal,
            return_log_prob=True,
            log_prob_key=LOG_PROB_KEY,
            default_interaction_type=InteractionType.RANDOM,
        )
        critic = CriticModule(self.trunk, self.critic_head)
        # kept out of the module registry so parameters / state_dict list each tensor once
        self.__dict__["actor"] = actor
        self.__dict__["critic"] = critic

    @property
    def state_shapes(self) -> dict[str, tuple[int, ...]]:
        return dict(self.trunk.base.state_shapes)

    @property
    def recurrent_keys(self) -> list[tuple[str, str]]:
        """Root keys of the hidden states, e.g. ``[("recurrent_state", "h_node")]``."""
        return list(self.trunk.state_keys)

    def heads(self, td: TensorDictBase) -> tuple[DiagNormal, Tensor]:
        """One trunk pass on ``td`` (either mode; the trunk's outputs are written into it), then
        both heads: the action distribution and the value ``[..., 1]``. What ``actor`` and
        ``critic`` compute, without their TensorDict-module machinery (the training hot path)."""
        self.trunk(td)
        feats = td.get(FEATURES_KEY)
        loc, scale = self.actor_head(feats)
        return DiagNormal(loc, scale), self.critic_head(feats)

    @torch.no_grad()
    def step(self, td: TensorDictBase) -> TensorDictBase:
        """Rollout step: writes a sampled ``action`` with ``loc``, ``scale``, its log-prob and
        ``state_value`` into ``td``: the keys, numbers and RNG draws of ``critic(actor(td))``."""
        dist, value = self.heads(td)
        action = dist.sample()
        td.set(LOC_KEY, dist.base_dist.loc)
        td.set(SCALE_KEY, dist.base_dist.scale)
        td.set(ACTION_KEY, action)
        td.set(LOG_PROB_KEY, dist.log_prob(action))
        td.set(VALUE_KEY, value)
        return td

    def act(self, td: TensorDictBase, deterministic: bool = True) -> TensorDictBase:
        """Evaluation step (no grad): the mean action if `deterministic`, else a sample."""
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        with torch.no_grad(), set_exploration_type(mode):
            return self.actor(td)

    @torch.no_grad()
    def add_values(self, rollout: TensorDictBase) -> TensorDictBase:
        """Write ``state_value`` and ``("next", "state_value")`` into a ``[*L, T]`` rollout.

        Both are computed in single-step mode on the flattened transitions, each with the hidden
        state stored with it (``recurrent_state`` before the step, ``("next",
        "recurrent_state")`` after it), so they are exact for every step, truncated ones
        included, and need no loop over T. Use with ``GAE(..., value_network=None)``; torchrl's
        own recurrent GAE paths get the last bootstrap value (non-shifted: every value after a
        reset) wrong.
        """
        keys = [*self.critic.in_keys]
        n = rollout.batch_size.numel()
        for sub in ((), ("next",)):
            src = rollout.get(sub) if sub else rollout
            flat = src.select(*keys, strict=False).reshape(n)
            value = self.critic(flat).get(VALUE_KEY)
            rollout.set((*sub, VALUE_KEY), value.reshape(*rollout.batch_size, 1))
        return rollout

    def initial_state(
        self,
        batch_size: int | tuple[int, ...] | torch.Size,
        device: torch.device | str | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> TensorDict:
        """Zero hidden states ``{"recurrent_state": {name: [*batch, ...]}}`` for `td.update`."""
        bs = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        inner = {
            k: torch.zeros(*bs, *s, dtype=dtype, device=device)
            for k, s in self.state_shapes.items()
        }
        return TensorDict({RECURRENT_KEY: inner}, batch_size=bs, device=device)

    def recurrent_spec(
        self, batch_size: tuple[int, ...] = (), device: torch.device | str | None = None
    ):
        """`Composite` spec of the hidden states (``("recurrent_state", name)``, Unbounded)."""
        from torchrl.data import Composite, Unbounded

        bs = torch.Size(batch_size)
        inner = Composite(
            {
                k: Unbounded(shape=(*bs, *s), dtype=torch.float32, device=device)
                for k, s in self.state_shapes.items()
            },
            shape=bs,
            device=device,
        )
        return Composite({RECURRENT_KEY: inner}, shape=bs, device=device)

    def make_primer(self):
        """`TensorDictPrimer` that zero-fills the hidden states at reset (optional: missing
        states read as zeros and ``is_init`` resets them anyway)."""
        from torchrl.envs import TensorDictPrimer

        return TensorDictPrimer(self.recurrent_spec(), expand_specs=True)
