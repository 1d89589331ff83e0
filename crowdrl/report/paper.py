"""The paper's published numbers (Tables I-II and the Fig. 8 text), for side-by-side reports.

`PAPER_TABLES` holds every cell of Tables I (ORCA) and II (SF) of Kim et al., keyed by
``(humans, reward group, method)``: the reward group is ``"tgrf"`` (With TGRF) or ``"without"``
(the reward of [13]); crowdrl runs of reward ``liu`` and ``liu_fork`` both stand for the latter
(`paper_reward_group`). SRs and ITRs are percents, NT seconds, PL metres, as printed.
``tests/data/tgrf_paper_tables.tex`` is a copy of the two LaTeX tables that a test parses and
compares with this dictionary.
"""

from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class PaperCell:
    """One row of Table I / II: Mean(σ) of SR, SR(%), NT(s), PL(m), ITR(%)."""

    SR_mean: float
    SR_std: float
    SR: float
    NT: float
    PL: float
    ITR: float


_ROWS = {  # (humans, reward group): {method: (SR_mean, SR_std, SR, NT, PL, ITR)}
    ("orca", "without"): {"dsrnn": (35.5, 7.697, 44.0, 20.48, 20.58, 15.45),
                          "nopred": (59.636, 4.848, 67.0, 17.49, 20.30, 17.22),
                          "constvel": (65.0, 8.023, 81.0, 17.34, 21.95, 6.15),
                          "truth": (5.545, 1.616, 5.0, 21.60, 23.89, 14.83),
                          "gst": (77.1, 5.718, 88.0, 14.18, 20.19, 7.38)},
    ("orca", "tgrf"): {"dsrnn": (30.5, 4.843, 40.0, 27.11, 25.19, 12.19),
                       "nopred": (59.364, 6.692, 72.0, 18.17, 21.92, 14.16),
                       "constvel": (87.909, 3.029, 92.0, 16.38, 22.33, 5.08),
                       "truth": (84.909, 4.776, 92.0, 17.13, 22.52, 5.30),
                       "gst": (94.091, 2.843, 97.0, 17.63, 23.81, 3.92)},
    ("sf", "without"): {"dsrnn": (29.8, 5.231, 36.0, 23.26, 27.13, 13.38),
                        "nopred": (12.091, 8.062, 28.0, 26.52, 34.98, 12.78),
                        "constvel": (92.182, 3.588, 96.0, 14.74, 21.49, 5.24),
                        "gst": (91.636, 2.267, 95.0, 13.74, 20.47, 5.37)},
    ("sf", "tgrf"): {"dsrnn": (48.6, 9.013, 62.0, 22.48, 25.26, 10.14),
                     "nopred": (77.364, 6.079, 87.0, 16.19, 21.95, 13.43),
                     "constvel": (95.273, 1.911, 98.0, 17.00, 23.55, 5.39),
                     "gst": (92.909, 3.579, 96.0, 15.37, 21.91, 5.81)},
}

PAPER_FIELDS = tuple(f.name for f in fields(PaperCell))

PAPER_TABLES: dict[tuple[str, str, str], PaperCell] = {
    (h, g, m): PaperCell(*v) for (h, g), rows in _ROWS.items() for m, v in rows.items()}

# Fig. 8 (GST + HH Attn, ORCA), from the text of §IV: the maximum SR over the checkpoint series
# ("up to a maximum of 95% ... the other reward functions achieved a maximum SR of 90%").
FIG8_MAX_SR = {"tgrf": 95.0, "others": 90.0}

PAPER_REWARD_GROUPS = {"tgrf": "tgrf", "liu": "without", "liu_fork": "without"}


def paper_reward_group(reward: str) -> str | None:
    """``"tgrf"`` / ``"without"``: the paper's reward group a crowdrl reward stands for."""
    return PAPER_REWARD_GROUPS.get(reward)


def paper_cell(humans: str, reward: str, method: str) -> PaperCell | None:
    """The paper's row for a crowdrl run group (None when the paper has none: another reward,
    a method variant such as ``gst+sfgst``, Truth under SF)."""
    group = paper_reward_group(reward)
    return None if group is None else PAPER_TABLES.get((humans, group, method))
