"""Shared pieces of the actor-critics: inits, GRU with resets, Gaussian head, the TensorDict trunk.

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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    InteractionType,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
)
from torch import Tensor, nn
from torch import distributions as D

from crowdrl._native import NativeExtension, ops_namespace, simd_cflags
from crowdrl.registry import add, lookup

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
# recurrent handling
# ----------------------------------------------------------------------------------------------
def is_batched(x: Tensor) -> bool:
    """True under functorch vmap, where data-dependent shapes and custom ops do not apply."""
    try:
        return bool(torch._C._functorch.is_batchedtensor(x))
    except AttributeError:  # pragma: no cover
        return False


# the GRU recurrence kernel (csrc/gru.cpp); -fopenmp for at::parallel_for, no -ffast-math
GRU_EXT = NativeExtension(
    "gru", [Path(__file__).resolve().parent / "csrc" / "gru.cpp"],
    ops_namespace("crowdrl_gru", "forward", "backward"),
    extra_cflags=["-O3", "-fopenmp", "-Wno-psabi", *simd_cflags()], extra_ldflags=["-fopenmp"],
    what="native GRU recurrence")


class GRURecurrence(torch.autograd.Function):
    """The native GRU recurrence: ``gi`` ``[M, T, S, 3H]`` (the input projections of every
    step), ``h0`` ``[M, S, H]``, ``keep`` ``[M, T]`` (0 = reset before the step) ->
    hidden states ``[M, T, S, H]``; W_hh's and b_hh's gradients in one product each."""

    @staticmethod
    def forward(ctx, gi: Tensor, h0: Tensor, keep: Tensor, w_hh: Tensor, b_hh: Tensor
                ) -> Tensor:
        save = any(ctx.needs_input_grad)
        hs, gates = GRU_EXT.require().forward(gi, h0, keep, w_hh, b_hh, save)
        ctx.save_for_backward(h0, keep, hs, gates, w_hh)
        return hs

    @staticmethod
    def backward(ctx, grad_hs: Tensor):
        h0, keep, hs, gates, w_hh = ctx.saved_tensors
        dgi, dgh, dh0, hp = GRU_EXT.require().backward(grad_hs.contiguous(), h0, keep, hs,
                                                       gates, w_hh)
        H = hs.shape[-1]
        dgh = dgh.view(-1, 3 * H)
        return dgi, dh0, None, dgh.t() @ hp.view(-1, H), dgh.sum(0)


class ResetGRU(nn.Module):
    """A one-layer GRU stepped over ``T`` with a hidden-state reset at ``is_init`` steps.

    Parameters live in an ``nn.GRU`` (orthogonal weights, zero biases as in the reference's
    `RNNBase`); the recurrence is stepped by hand so that resets can happen at any step for any
    row: on the CPU by the native kernel `GRURecurrence` (``backend``: `crowdrl._native.BACKENDS`,
    None = the process default, ``CROWDRL_GRU_NATIVE=0`` = torch), else with `torch.gru_cell`
    (nn.GRU's math). Both compute the same function (float rounding differs). The same code
    serves the single-step (``T = 1``) and the sequence mode, so both give the same numbers.
    """

    def __init__(self, input_size: int, hidden_size: int, backend: str | None = None) -> None:
        super().__init__()
        self.gru = nn.GRU(input_size, hidden_size)
        for name, param in self.gru.named_parameters():
            if "bias" in name:
                nn.init.zeros_(param)
            else:
                nn.init.orthogonal_(param)
        self.hidden_size = hidden_size
        self.backend = backend

    def forward(self, x: Tensor, h0: Tensor, is_init: Tensor) -> Tensor:
        """Run the GRU.

        Args:
            x: inputs ``[M, T, *S, in]`` (``S``: extra per-row dims, e.g. the humans of DS-RNN).
            h0: hidden state before step 0, ``[M, *S, H]``.
            is_init: ``[M, T]`` bool; the hidden state is zeroed before step ``t`` where True.

        Returns:
            hidden states after every step, ``[M, T, *S, H]`` (for one layer = the outputs).
        """
        H, I = self.hidden_size, x.shape[-1]
        g = self.gru
        if GRU_EXT.applies(self.backend, x, h0, grad_ok=True) and not is_batched(x):
            M, T = x.shape[:2]
            gi = F.linear(x, g.weight_ih_l0, g.bias_ih_l0).reshape(M, T, -1, 3 * H)
            keep = (~is_init).to(x.dtype)
            hs = GRURecurrence.apply(gi, h0.reshape(M, -1, H).contiguous(), keep.contiguous(),
                                     g.weight_hh_l0, g.bias_hh_l0)
            return hs.view(*x.shape[:-1], H)
        # unbind (not x[:, t]) so that the backward is one stack, not a zero-filled full-size
        # gradient per step; torch.gru_cell runs the gates in C++ (the same ops as nn.GRU)
        xs = x.unbind(1)
        keep = (~is_init).to(x.dtype).reshape(*is_init.shape, *([1] * (h0.dim() - 1)))
        keep = keep.unbind(1)
        h = h0
        outs = []
        for t in range(len(xs)):
            h = torch.gru_cell(
                xs[t].reshape(-1, I),
                (h * keep[t]).reshape(-1, H),
                g.weight_ih_l0,
                g.weight_hh_l0,
                g.bias_ih_l0,
                g.bias_hh_l0,
            ).view(h0.shape)
            outs.append(h)
        return torch.stack(outs, 1)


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


# ----------------------------------------------------------------------------------------------
# heads and distribution
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# actor-critic
# ----------------------------------------------------------------------------------------------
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


# ----------------------------------------------------------------------------------------------
# the policy registry
# ----------------------------------------------------------------------------------------------
PolicyBuilder = Callable[..., tuple[TrunkBase, int]]
POLICIES: dict[str, PolicyBuilder] = {}
POLICY_MACS: dict[str, Callable[..., int]] = {}
POLICY_ENV_FIELDS: dict[str, tuple[str, ...]] = {}


def register_policy(name: str, build: PolicyBuilder, *, macs: Callable[..., int] | None = None,
                    env_fields: tuple[str, ...] = (), replace: bool = False) -> PolicyBuilder:
    """Register a policy network: ``build(size, num_humans, edge_dim, **options)`` returns
    ``(base, head_hidden)``, a `TrunkBase` and the width of the actor and value heads put on
    it; ``macs(size, num_humans, edge_dim, **options)`` (optional) its multiply-adds per step.
    ``env_fields``: `crowdrl.sim.config.SimConfig` fields the builder also takes as keyword
    arguments (e.g. a lidar branch's ``lidar_rays``); a run's factory passes the run's values.

    To add a policy: a `TrunkBase` subclass (``obs_keys``, ``state_shapes``, ``feature_dim``,
    ``forward``) and its builder in a file of your own, one ``register_policy`` line, and a
    method using it (`crowdrl.methods.register_method`); ``plugins=[module]`` imports the file
    in every process of a grid.
    """
    add(POLICIES, name, build, kind="policy", replace=replace)
    if macs is not None:
        POLICY_MACS[name] = macs
    POLICY_ENV_FIELDS[name] = tuple(env_fields)
    return build


def policy_env_fields(name: str) -> tuple[str, ...]:
    """The `SimConfig` fields a registered policy's builder takes (`register_policy`)."""
    _policy(name)
    return POLICY_ENV_FIELDS.get(name, ())


def _policy(name: str) -> PolicyBuilder:
    return lookup(POLICIES, name, kind="policy", adder="register_policy")


def build_actor_critic(
    policy: str,
    *,
    size: str = "paper",
    num_humans: int = 20,
    edge_dim: int = 12,
    device: torch.device | str = "cpu",
    **options: Any,
) -> ActorCritic:
    """Build a registered actor-critic: HH Attn (``"hh_attn"``, the reference's
    `selfAttn_merge_SRNN`), DS-RNN (``"dsrnn"``, `SRNN`) or one added by `register_policy`.

    Args:
        policy: a name of `POLICIES`.
        size: ``"paper"`` (reference widths) or ``"small"`` (reduced widths for CPU work).
        num_humans: N, rows of ``spatial_edges``.
        edge_dim: E, columns of ``spatial_edges`` (2 without prediction, 12 with).
        device: where the parameters live.
        options: the policy's own, e.g. HH Attn's ``pack_detected`` (per-human layers for
            detected rows only: exact, needs a host sync, so the default ``None`` packs on CPU
            only).
    """
    base, head_hidden = _policy(policy)(size, num_humans, edge_dim, **options)
    return ActorCritic(base, head_hidden).to(device)


def policy_mflops(
    policy: str,
    size: str = "paper",
    num_humans: int = 20,
    edge_dim: int = 12,
    *,
    detected: int | None = None,
    fused: bool = False,
) -> float:
    """Forward cost in MFLOP per env step (trunk + actor + critic heads; matmul MACs x 2).

    With the defaults this is the reference architecture computed densely over all N humans.
    `detected` / `fused` (HH Attn) give the cost of what crowdrl actually runs: per-human layers
    for detected rows only, and the Linear pairs q/k/v -> in_proj and out_proj -> spatial_linear
    composed into one matmul each (see `hh_attn`).

    N = 20 (E = 12 for HH Attn, E = 2 for DS-RNN): HH Attn paper 83.7, small 1.70;
    DS-RNN paper 11.9, small 0.97 (E = 12: 12.0 and 0.98).
    """
    _policy(policy)
    if policy not in POLICY_MACS:
        raise ValueError(f"policy {policy!r} was registered without macs: no cost model")
    extra = {"detected": detected, "fused": fused} if policy == "hh_attn" else {}
    return 2.0 * POLICY_MACS[policy](size, num_humans, edge_dim, **extra) / 1e6
