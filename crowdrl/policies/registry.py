"""The policy registry (`POLICIES`, `register_policy`), the factory of an actor-critic from a
registered policy (`build_actor_critic`) and the per-step cost model (`policy_mflops`)."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any

import torch

from crowdrl.policies.actor_critic import ActorCritic
from crowdrl.policies.common import TrunkBase
from crowdrl.registry import add, lookup

PolicyBuilder = Callable[..., tuple[TrunkBase, int]]
POLICIES: dict[str, PolicyBuilder] = {}
POLICY_MACS: dict[str, Callable[..., int]] = {}
POLICY_ENV_FIELDS: dict[str, tuple[str, ...]] = {}
POLICY_TRUNKS: dict[str, type[TrunkBase]] = {}


def register_policy(name: str, build: PolicyBuilder, *, macs: Callable[..., int] | None = None,
                    env_fields: tuple[str, ...] = (), trunk: type[TrunkBase] | None = None,
                    replace: bool = False) -> PolicyBuilder:
    """Register a policy network: ``build(size, num_humans, edge_dim, **options)`` returns
    ``(base, head_hidden)``, a `TrunkBase` and the width of the actor and value heads put on
    it; ``macs(size, num_humans, edge_dim, **options)`` (optional) its multiply-adds per step.
    ``env_fields``: `crowdrl.sim.config.SimConfig` fields the builder also takes as keyword
    arguments (e.g. a lidar branch's ``lidar_rays``); a run's factory passes the run's values.
    ``trunk``: the `TrunkBase` subclass ``build`` returns, so that its class attributes (e.g.
    ``any_crowd_size``, `policy_any_crowd_size`) answer without building a net; checked at
    every build.

    To add a policy: a `TrunkBase` subclass (``obs_keys``, ``state_shapes``, ``feature_dim``,
    ``forward``) and its builder in a file of your own, one ``register_policy`` line, and a
    method using it (`crowdrl.methods.register_method`); ``plugins=[module]`` imports the file
    in every process of a grid.
    """
    add(POLICIES, name, build, kind="policy", replace=replace)
    if macs is not None:
        POLICY_MACS[name] = macs
    POLICY_ENV_FIELDS[name] = tuple(env_fields)
    POLICY_TRUNKS.pop(name, None)
    if trunk is not None:
        POLICY_TRUNKS[name] = trunk
    return build


def policy_env_fields(name: str) -> tuple[str, ...]:
    """The `SimConfig` fields a registered policy's builder takes (`register_policy`)."""
    _policy(name)
    return POLICY_ENV_FIELDS.get(name, ())


def policy_any_crowd_size(name: str, build: Callable[[], ActorCritic]) -> bool:
    """Whether the registered policy ``name`` runs on any crowd size (`TrunkBase.any_crowd_size`):
    its registered trunk class's attribute, else that of the net ``build()`` makes (a policy
    registered without ``trunk``)."""
    _policy(name)
    if name in POLICY_TRUNKS:
        return bool(POLICY_TRUNKS[name].any_crowd_size)
    return bool(getattr(build().trunk.base, "any_crowd_size", False))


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
    trunk = POLICY_TRUNKS.get(policy)
    if trunk is not None and not isinstance(base, trunk):
        raise TypeError(f"policy {policy!r}: its builder made a {type(base).__name__}, not the "
                        f"registered trunk {trunk.__name__}")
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
    `detected` / `fused` (HH Attn and its lidar variant) give the cost of what crowdrl actually
    runs: per-human layers for detected rows only, and the Linear pairs q/k/v -> in_proj and
    out_proj -> spatial_linear composed into one matmul each (see `hh_attn`).

    N = 20 (E = 12 for HH Attn, E = 2 for DS-RNN): HH Attn paper 83.7, small 1.70;
    DS-RNN paper 11.9, small 0.97 (E = 12: 12.0 and 0.98).
    """
    _policy(policy)
    if policy not in POLICY_MACS:
        raise ValueError(f"policy {policy!r} was registered without macs: no cost model")
    macs = POLICY_MACS[policy]
    # the options of what is actually run, passed only when asked for (a cost model that has
    # none, e.g. DS-RNN's, is dense already)
    extra = {k: v for k, v in (("detected", detected), ("fused", fused)) if v not in (None, False)}
    try:
        inspect.signature(macs).bind(size, num_humans, edge_dim, **extra)
    except TypeError:
        raise ValueError(f"policy {policy!r}: its cost model takes no {sorted(extra)}") from None
    return 2.0 * macs(size, num_humans, edge_dim, **extra) / 1e6
