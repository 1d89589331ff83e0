"""Named reward presets: the five rewards the TGRF paper compares (Tables I-II, Fig. 8).

- ``tgrf``: the paper's reward (eqs. 3-6, §IV-B: w_disc 0.25, mu 0, sigma_disc 0.2, d_disc 0.5,
  w_pot 1.5, sigma_pot 1000, r_goal 10, r_col -10) as the TGRF code applies it. Default amplitude
  ``disc_amplitude="code"``: peak r_disc = w_disc * r_col = -2.5, because that code produced the
  paper's numbers; ``"paper"`` gives the eq. 3-literal -0.25. r_pred is [13]'s, scaled by this
  r_col (-2.5, -1.25, ..., -0.15625).
- ``liu``: GST + HH Attn [13] ("Without TGRF", CN++ config): linear r_disc below 0.25 m,
  factor 10 * dt (range [-0.625, 0)), k_pot 2 (3 unicycle), r_pred -5 ... -0.3125.
- ``liu_fork``: the TGRF fork's own "previous paper" mode (``danger_zone_type='future'``), which
  keeps the shared TGRF config: r_col -10, linear r_disc below 0.5 m, factor 10 * dt (range
  [-1.25, 0)), r_pot 1.5 * dD (the line shared with the TGRF mode), r_pred -2.5 ... -0.15625. A
  sensitivity check for what "[13]" means in the paper; ``liu`` fits its "nine-fold" remark.
- ``dsrnn``: DS-RNN [17] (DSRNN config): as ``liu`` without r_pred, k_pot 2, spin factor 2.
- ``scan`` [16] and ``camrl`` [31]: **reconstructions** (their published reward formulas could not
  be retrieved here); see each ``provenance`` string and docs/rewards.md.

Use `get_preset` (it returns a validated copy); treat `PRESETS` as read-only. `PRESETS` is the
one source of the Hydra group ``reward`` (`crowdrl.config.register_configs`).
"""

from __future__ import annotations

from dataclasses import replace

from crowdrl.rewards.config import RewardConfig

PRESETS: dict[str, RewardConfig] = {
    "tgrf": RewardConfig(
        provenance=(
            "published: Kim et al. 2024, TGRF, eqs. 3-6 and §IV-B; amplitude and r_pred as applied "
            "by JinnnK/TGRF crowd_sim_var_num.py (danger_zone_type='gaussian')"
        ),
    ),
    "liu": RewardConfig(
        r_col=-20.0,
        d_disc=0.25,
        disc_shape="linear",
        disc_factor=10.0,
        pot_shape="linear",
        pot_factor=2.0,
        pot_factor_unicycle=3.0,
        provenance=(
            "published: Liu et al. 2023 [13] (GST + HH Attn), CrowdNav_Prediction_AttnGraph "
            "config.py / crowd_sim_pred.py"
        ),
    ),
    "liu_fork": RewardConfig(
        d_disc=0.5,
        disc_shape="linear",
        disc_factor=10.0,
        provenance=(
            "published: the 'previous paper' reward of JinnnK/TGRF (reward.danger_zone_type="
            "'future', README.md:67-69) with its shared config: crowd_nav/configs/config.py:31-32,"
            "47 (r_goal 10, r_col -10, discomfort_dist 0.5); crowd_sim/envs/crowd_sim_var_num.py:"
            "509-510,565-571 (danger d_min < 0.5 in training, r_disc 10 * (d_min - 0.5) * dt), "
            ":573-580 (r_pot 1.5 * dD, shared with 'gaussian'), :586-596 (r_spin, r_back); "
            "crowd_sim_pred.py:224-236 and rl/vec_env/vec_pretext_normalize.py:148-183 (r_pred "
            "r_col / 2^(k+1))"
        ),
    ),
    "dsrnn": RewardConfig(
        r_col=-20.0,
        d_disc=0.25,
        disc_shape="linear",
        disc_factor=10.0,
        pot_shape="linear",
        pot_factor=2.0,
        pot_factor_unicycle=2.0,
        use_pred=False,
        spin_factor=2.0,
        provenance=(
            "published: Liu et al. 2021 [17] (DS-RNN), CrowdNav_DSRNN config.py / crowd_sim.py"
        ),
    ),
    "scan": RewardConfig(
        r_col=-20.0,
        d_disc=0.25,
        disc_shape="exponential",
        disc_amplitude="paper",
        w_disc=0.625,
        sigma_disc=0.1,
        pot_shape="linear",
        pot_factor=2.0,
        pot_factor_unicycle=3.0,
        is_reconstruction=True,
        provenance=(
            "reconstruction: SCAN (Oh et al. 2022 [16]) reward not retrievable; TGRF §II-B says it "
            "uses the same four terms with another shape: exponential r_disc "
            "-0.625 * exp(-d_min / 0.1) below 0.25 m (same peak and zone as [13]), CN++ terminal "
            "rewards, k_pot 2, [13]'s r_pred (Fig. 8 trains every reward on GST + HH Attn)"
        ),
    ),
    "camrl": RewardConfig(
        r_col=-20.0,
        d_disc=0.25,
        disc_shape="linear",
        disc_factor=10.0,
        danger_zone="warning",
        zone_speed_gain=0.5,
        zone_sector=True,
        pot_shape="linear",
        pot_factor=2.0,
        pot_factor_unicycle=3.0,
        is_reconstruction=True,
        provenance=(
            "reconstruction: CAM-RL (Samsani et al. 2023 [31]) reward not retrievable; speed-"
            "dependent warning zones after [29]-[30]: reach 0.25 + 0.5 |v_h| m beyond the human's "
            "surface in a heading sector of angle 11pi/6 exp(-1.4 |v_h|) + pi/6, linear penalty "
            "10 * dt * intrusion depth, CN++ terminal rewards, k_pot 2, [13]'s r_pred"
        ),
    ),
}


def get_preset(name: str, **overrides: object) -> RewardConfig:
    """A validated copy of preset ``name`` with ``overrides`` applied (ValueError if unknown)."""
    if name not in PRESETS:
        raise ValueError(f"unknown reward preset {name!r}; valid presets: {sorted(PRESETS)}")
    unknown = set(overrides) - set(RewardConfig.field_names())
    if unknown:
        raise ValueError(f"unknown RewardConfig field(s) {sorted(unknown)} for preset {name!r}")
    return replace(PRESETS[name], **overrides).validate()
