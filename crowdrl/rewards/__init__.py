"""Rewards: the TGRF (eq. 2), the reward terms, their composition (eq. 6) and named presets.

See docs/rewards.md for the formulas, the presets and the reference-code quirks they reproduce.
"""

from crowdrl.rewards.compose import (
    TERM_NAMES,
    Outcome,
    RewardFunction,
    RewardOutput,
    resolve_pred_timing,
)
from crowdrl.rewards.config import RewardConfig
from crowdrl.rewards.presets import PRESETS, get_preset
from crowdrl.rewards.terms import (
    pot_weight,
    pred_penalties,
    r_back,
    r_col,
    r_disc,
    r_goal,
    r_pot,
    r_pred,
    r_spin,
    r_timeout,
    warning_zone_distance,
)
from crowdrl.rewards.tgrf import normal_pdf, tgrf

__all__ = [
    "PRESETS",
    "TERM_NAMES",
    "Outcome",
    "RewardConfig",
    "RewardFunction",
    "RewardOutput",
    "get_preset",
    "normal_pdf",
    "pot_weight",
    "pred_penalties",
    "r_back",
    "r_col",
    "r_disc",
    "r_goal",
    "r_pot",
    "r_pred",
    "r_spin",
    "r_timeout",
    "resolve_pred_timing",
    "tgrf",
    "warning_zone_distance",
]
