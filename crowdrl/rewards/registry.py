"""Reward terms by name: `REWARD_TERMS`, filled by `register_term`.

A term is ``fn(state, reward) -> Tensor [B]``: ``state`` is the TensorDict of the assessed step
(`STEP_KEYS` below, batch ``[B]``), ``reward`` the `crowdrl.rewards.RewardFunction` calling it
(its ``config``, ``kinematics``, ``dt``, ``use_pred``, ``pot_weight``). ``when`` says on which
steps the term counts (the outcome precedence of eq. 6 is applied once, by the caller); the term
is 0 on the other steps.

To add a reward term: in a file of your own,

    @register_term("r_heading", when="running")
    def r_heading(state, reward):
        return -reward.config.term_params["heading_weight"] * ...

then list it in a reward config's ``extra_terms`` (with its numbers in ``term_params``), and
name the file in the run's ``plugins`` so every process imports it (examples/custom_reward.py).
Its value is logged like the built-in ones (``reward_terms/<name>``, ``<name>_per_step``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from tensordict import TensorDictBase
from torch import Tensor

from crowdrl.registry import add, lookup

# on which steps a term counts: an outcome of the precedence timeout > collision > goal >
# danger > nothing, "running" (danger or nothing) or "always"
WHEN = ("timeout", "collision", "goal", "danger", "nothing", "running", "always")

# the built-in terms (registered by crowdrl.rewards.compose), in the order they are summed; a
# config's extra_terms follow them
TERM_NAMES = ("r_goal", "r_col", "r_timeout", "r_disc", "r_pot", "r_pred", "r_spin", "r_back")

# the keys of the assessed-step TensorDict every term may read (each [B, ...])
STEP_KEYS = {
    "outcome": "[B] int64, the simulator's outcome code (crowdrl.sim.outcome.Outcome)",
    "d_min": "[B] surface distance to the closest human (m)",
    "d_zone": "[B] the distance compared with d_disc (d_min, or the warning-zone distance)",
    "d_obst": "[B] surface distance robot - nearest static obstacle (m; scenes with obstacles "
              "only, crowdrl.sim.core.obstacle_distance)",
    "goal_dist": "[B] D_t, the robot centre's distance to its goal",
    "potential": "[B] D_prev, the goal distance of the last step that updated it",
    "robot_pos": "[B, 2]", "robot_vel": "[B, 2]", "robot_goal": "[B, 2]",
    "robot_theta": "[B] heading (rad)",
    "human_pos": "[B, N, 2]", "human_vel": "[B, N, 2]", "human_goal": "[B, N, 2]",
    "human_radius": "[B, N]",
    "cmd_v": "[B] the robot's commanded speed (unicycle: after accumulation, may be < 0)",
    "cmd_dtheta": "[B] the commanded heading change (0 for a holonomic robot)",
    "pred_pos": "[B, N, K, 2] predicted human positions (methods with a predictor only)",
    "pred_mask": "[B, N] which humans have predictions (methods with a predictor only)",
}

TermFn = Callable[[TensorDictBase, Any], Tensor]  # (state, crowdrl.rewards.RewardFunction)


@dataclass(frozen=True)
class RewardTerm:
    """A registered reward term: its name, function and the steps it counts on."""

    name: str
    fn: TermFn
    when: str


REWARD_TERMS: dict[str, RewardTerm] = {}


def register_term(name: str, *, when: str, replace: bool = False) -> Callable[[TermFn], TermFn]:
    """Decorator: register ``fn(state, reward) -> [B]`` as reward term ``name``."""
    if when not in WHEN:
        raise ValueError(f"register_term({name!r}): when must be one of {WHEN}, got {when!r}")
    if not name.isidentifier():
        raise ValueError(f"register_term: a term name must be an identifier, got {name!r}")

    def register(fn: TermFn) -> TermFn:
        add(REWARD_TERMS, name, RewardTerm(name, fn, when), kind="reward term", replace=replace)
        return fn

    return register


def get_term(name: str) -> RewardTerm:
    """The registered term ``name`` (ValueError naming the registered ones if unknown)."""
    return lookup(REWARD_TERMS, name, kind="reward term", adder="register_term")
