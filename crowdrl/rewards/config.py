"""`RewardConfig`: every reward hyperparameter as a plain field (usable as a Hydra schema).

The defaults are the TGRF paper's reward (§III-B-3, §IV-B) as the TGRF code applies it; see
`crowdrl.rewards.presets` for the other rewards and docs/rewards.md for the formulas.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from crowdrl.rewards.registry import REWARD_TERMS, TERM_NAMES
from crowdrl.rewards.terms import DISC_SHAPES, POT_SHAPES

DISC_AMPLITUDES = ("code", "paper")
DANGER_ZONES = ("circle", "warning")
PRED_TIMINGS = ("auto", "pre_move", "post_move")


@dataclass
class RewardConfig:
    """Reward hyperparameters (plain float / int / str / bool fields, and the added terms).

    Terminal rewards: ``r_goal``, ``r_col``, ``r_timeout``.

    r_disc (danger zone ``d < d_disc``, metres of surface distance):
      ``disc_shape`` linear | tgrf | exponential; ``disc_factor`` (linear:
      ``factor * (d - d_disc) * dt``);
      ``w_disc``, ``mu_disc``, ``sigma_disc`` (tgrf / exponential); ``disc_amplitude`` "code" gives
      the peak ``w_disc * r_col`` (TGRF code: ``collision_penalty * penalty_intensity`` = -2.5) and
      "paper" the eq. 3-literal ``-w_disc`` (-0.25). ``danger_zone`` "circle" uses d_min;
      "warning" uses speed-dependent zones of reach ``d_disc + zone_speed_gain * |v_h|`` (optionally
      a heading sector, ``zone_sector``), which need the human states at call time.

    r_pot: ``pot_shape`` linear (``pot_factor``; ``pot_factor_unicycle`` for unicycle robots, 3 in
      CN++) | tgrf (eq. 4, ``w_pot`` * TGRF at its own mean = ``w_pot``). With
      ``freeze_potential_in_danger`` (reference quirk, default True) D_prev is only updated on
      "nothing" steps, so progress made during danger steps is paid on the next non-danger step.

    r_pred: ``use_pred``; hit radius ``pred_radius`` (0.6 centre distance); penalty
      ``r_col / 2^(k + pred_exponent_offset)``, offset 1 = reference code, 0 = eq. 5 as printed.
      ``r_pred_timing``: "pre_move" (the pre-move robot against the previous observation's
      predictions: the reference env, Truth / Const vel), "post_move" (the moved robot against
      the fresh predictions, 0 on done steps: the reference's GST wrapper) or "auto" (the
      reference's choice per predictor: post_move for GST, pre_move otherwise).

    Unicycle only: ``spin_factor`` (r_spin = -factor dtheta^2), ``back_factor`` (r_back).

    Added terms (crowdrl.rewards.registry): ``extra_terms`` names registered terms summed after
    the built-in ones; ``term_params`` holds their numbers (read by the terms themselves).

    ``provenance`` ("published: ..." or "reconstruction: ...") and ``is_reconstruction`` say where
    a preset's values come from.
    """

    r_goal: float = 10.0
    r_col: float = -10.0
    r_timeout: float = 0.0
    d_disc: float = 0.5
    disc_shape: str = "tgrf"
    disc_amplitude: str = "code"
    w_disc: float = 0.25
    mu_disc: float = 0.0
    sigma_disc: float = 0.2
    disc_factor: float = 10.0
    danger_zone: str = "circle"
    zone_speed_gain: float = 0.0
    zone_sector: bool = False
    robot_radius: float = 0.3
    pot_shape: str = "tgrf"
    pot_factor: float = 2.0
    pot_factor_unicycle: float = 3.0
    w_pot: float = 1.5
    mu_pot: float = 0.0
    sigma_pot: float = 1000.0
    freeze_potential_in_danger: bool = True
    use_pred: bool = True
    pred_radius: float = 0.6
    pred_exponent_offset: int = 1
    r_pred_timing: str = "auto"
    spin_factor: float = 4.5
    back_factor: float = 2.0
    extra_terms: list[str] = field(default_factory=list)
    term_params: dict[str, float] = field(default_factory=dict)
    provenance: str = "custom"
    is_reconstruction: bool = False

    def validate(self) -> RewardConfig:
        """Raise ValueError naming the offending field; return self for chaining."""
        for name, value in (("sigma_disc", self.sigma_disc), ("sigma_pot", self.sigma_pot)):
            if not value > 0:
                raise ValueError(f"RewardConfig.{name} must be > 0, got {value}")
        for name in ("d_disc", "pred_radius", "robot_radius", "zone_speed_gain"):
            value = getattr(self, name)
            if not value >= 0:
                raise ValueError(f"RewardConfig.{name} must be >= 0, got {value}")
        if self.pred_exponent_offset < 0:
            raise ValueError(
                f"RewardConfig.pred_exponent_offset must be >= 0, got {self.pred_exponent_offset}"
            )
        for name, allowed in (
            ("disc_shape", DISC_SHAPES),
            ("pot_shape", POT_SHAPES),
            ("disc_amplitude", DISC_AMPLITUDES),
            ("danger_zone", DANGER_ZONES),
            ("r_pred_timing", PRED_TIMINGS),
        ):
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"RewardConfig.{name} must be one of {allowed}, got {value!r}")
        for name in self.extra_terms:
            if name in TERM_NAMES or list(self.extra_terms).count(name) > 1:
                raise ValueError(f"RewardConfig.extra_terms: {name!r} is listed twice or is a "
                                 f"built-in term {TERM_NAMES}")
            if name not in REWARD_TERMS:
                raise ValueError(f"RewardConfig.extra_terms: unknown reward term {name!r}; "
                                 f"registered: {sorted(REWARD_TERMS)} (a plugin module "
                                 "registering it must be imported first: plugins=[module])")
        return self

    @property
    def disc_peak(self) -> float:
        """The r_disc value at ``d = mu_disc`` for the tgrf / exponential shapes."""
        return self.w_disc * self.r_col if self.disc_amplitude == "code" else -self.w_disc

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """All field names (for override checks and docs)."""
        return tuple(f.name for f in fields(cls))
