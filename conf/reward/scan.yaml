# Generated from crowdrl.rewards.PRESETS (preset 'scan'); tests/test_config.py checks they agree.
name: scan
r_goal: 10.0
r_col: -20.0
r_timeout: 0.0
d_disc: 0.25
disc_shape: exponential
disc_amplitude: paper
w_disc: 0.625
mu_disc: 0.0
sigma_disc: 0.1
disc_factor: 10.0
danger_zone: circle
zone_speed_gain: 0.0
zone_sector: false
robot_radius: 0.3
pot_shape: linear
pot_factor: 2.0
pot_factor_unicycle: 3.0
w_pot: 1.5
mu_pot: 0.0
sigma_pot: 1000.0
freeze_potential_in_danger: true
use_pred: true
pred_radius: 0.6
pred_exponent_offset: 1
r_pred_timing: auto
spin_factor: 4.5
back_factor: 2.0
extra_terms: []
term_params: {}
provenance: "reconstruction: SCAN (Oh et al. 2022 [16]) reward not retrievable; TGRF\
  \ \xA7II-B says it uses the same four terms with another shape: exponential r_disc\
  \ -0.625 * exp(-d_min / 0.1) below 0.25 m (same peak and zone as [13]), CN++ terminal\
  \ rewards, k_pot 2, [13]'s r_pred (Fig. 8 trains every reward on GST + HH Attn)"
is_reconstruction: true
