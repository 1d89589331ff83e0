"""``r_obst``: a TGRF-shaped discomfort penalty near static obstacles, registered the way a
plugin adds a term (`crowdrl.rewards.registry.register_term`).

Opt-in: list it in a reward config's ``extra_terms`` (no preset has it). Its numbers are
``term_params`` entries, each with a default (:data:`R_OBST_DEFAULTS`):

- ``obst_height`` (-2.5): the penalty at contact, TGRF's w; the default is the TGRF preset's
  r_disc peak ``w_disc * r_col = 0.25 * -10``;
- ``obst_sigma`` (0.2 m): the Gaussian's width, as the TGRF preset's ``sigma_disc``;
- ``obst_range`` (0.5 m): the penalty applies where the robot's surface distance to the
  nearest obstacle ``d_obst`` is below it, as ``d_disc`` for the humans.

``r_obst = TGRF(obst_height, 0, obst_sigma; d_obst)`` for ``d_obst < obst_range``, else 0, on
running steps (danger or nothing; a collision is r_col's). 0 in a scene without obstacles.
E.g. ``RewardConfig(extra_terms=["r_obst"], term_params={"obst_sigma": 0.3})``, or on the
command line ``reward.extra_terms=[r_obst]``.
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

from crowdrl.rewards import terms as T
from crowdrl.rewards.registry import register_term

R_OBST_DEFAULTS = {"obst_height": -2.5, "obst_sigma": 0.2, "obst_range": 0.5}


def r_obst_params(term_params: dict[str, float]) -> dict[str, float]:
    """The r_obst numbers of a config's ``term_params`` (defaults filled in); ValueError naming
    the field for a non-positive sigma or a negative range."""
    p = {k: float(term_params.get(k, v)) for k, v in R_OBST_DEFAULTS.items()}
    if not p["obst_sigma"] > 0:
        raise ValueError(f"term_params.obst_sigma must be > 0, got {p['obst_sigma']}")
    if not p["obst_range"] >= 0:
        raise ValueError(f"term_params.obst_range must be >= 0, got {p['obst_range']}")
    return p


@register_term("r_obst", when="running")
def r_obst(state: TensorDictBase, reward: Any) -> Tensor:
    """The obstacle discomfort penalty of the step (0 without obstacles)."""
    p = r_obst_params(reward.config.term_params)
    if "d_obst" not in state.keys():
        return torch.zeros_like(state["d_min"])
    return T.r_obst(state["d_obst"], height=p["obst_height"], sigma=p["obst_sigma"],
                    reach=p["obst_range"])
