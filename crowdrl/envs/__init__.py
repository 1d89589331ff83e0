"""Environments: the batched TorchRL ``CrowdNavEnv`` and its single-env gymnasium adapter.

The adapter (`crowdrl.envs.gym_adapter`, ``CrowdNavGymEnv``) imports gymnasium; it loads on
first use of its names here, and ``gymnasium.make("crowdrl/CrowdNav-v0")`` finds it by its
entry point (registered by ``import crowdrl``).
"""

from typing import Any

from crowdrl.envs.crowdnav import CrowdNavEnv

__all__ = ["CrowdNavEnv", "CrowdNavGymEnv", "register"]


def register() -> None:
    """Register ``crowdrl/CrowdNav-v0`` (idempotent; ``import crowdrl`` already does it)."""
    import crowdrl

    crowdrl._register_gym()


def __getattr__(name: str) -> Any:
    if name == "CrowdNavGymEnv":
        from crowdrl.envs.gym_adapter import CrowdNavGymEnv

        return CrowdNavGymEnv
    raise AttributeError(f"module 'crowdrl.envs' has no attribute {name!r}")
