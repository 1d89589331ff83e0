"""Rewards: the TGRF (eq. 2), the reward terms (a registry), their composition (eq. 6), presets.

See docs/rewards.md for the formulas, the presets and the reference-code quirks they reproduce.
"""

from crowdrl.rewards.compose import (
    TERM_NAMES,
    Outcome,
    RewardFunction,
    RewardOutput,
    resolve_pred_timing,
    step_state,
)
from crowdrl.rewards.config import RewardConfig
from crowdrl.rewards.obstacle_term import R_OBST_DEFAULTS
from crowdrl.rewards.presets import PRESETS, get_preset
from crowdrl.rewards.registry import REWARD_TERMS, STEP_KEYS, RewardTerm, get_term, register_term
from crowdrl.rewards.terms import (
    pot_weight,
    pred_penalties,
    r_back,
    r_col,
    r_disc,
    r_goal,
    r_obst,
    r_pot,
    r_pred,
    r_spin,
    r_timeout,
    warning_zone_distance,
)
from crowdrl.rewards.tgrf import normal_pdf, tgrf

__all__ = [
    "PRESETS",
    "REWARD_TERMS",
    "R_OBST_DEFAULTS",
    "STEP_KEYS",
    "TERM_NAMES",
    "Outcome",
    "RewardConfig",
    "RewardFunction",
    "RewardOutput",
    "RewardTerm",
    "get_preset",
    "get_term",
    "normal_pdf",
    "pot_weight",
    "pred_penalties",
    "r_back",
    "r_col",
    "r_disc",
    "r_goal",
    "r_obst",
    "r_pot",
    "r_pred",
    "r_spin",
    "r_timeout",
    "register_term",
    "resolve_pred_timing",
    "step_state",
    "tgrf",
    "warning_zone_distance",
]
