"""crowdrl: batched crowd-navigation reinforcement learning in torch (TGRF reproduction)."""

__version__ = "0.1.0"
# gymnasium's TimeLimit for crowdrl/CrowdNav-v0: > the 197 steps of the reference's 49 s timeout,
# which ends every episode first (a safety net only)
GYM_MAX_EPISODE_STEPS = 200


def _register_gym() -> None:
    try:
        import gymnasium as gym
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "crowdrl/CrowdNav-v0" not in gym.registry:
        gym.register(id="crowdrl/CrowdNav-v0",
                     entry_point="crowdrl.envs.gym_adapter:CrowdNavGymEnv",
                     max_episode_steps=GYM_MAX_EPISODE_STEPS)


_register_gym()
