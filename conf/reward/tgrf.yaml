# Generated from crowdrl.rewards.PRESETS (preset 'tgrf'); tests/test_config.py checks they agree.
name: tgrf
r_goal: 10.0
r_col: -10.0
r_timeout: 0.0
d_disc: 0.5
disc_shape: tgrf
disc_amplitude: code
w_disc: 0.25
mu_disc: 0.0
sigma_disc: 0.2
disc_factor: 10.0
danger_zone: circle
zone_speed_gain: 0.0
zone_sector: false
robot_radius: 0.3
pot_shape: tgrf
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
provenance: "published: Kim et al. 2024, TGRF, eqs. 3-6 and \xA7IV-B; amplitude and\
  \ r_pred as applied by JinnnK/TGRF crowd_sim_var_num.py (danger_zone_type='gaussian')"
is_reconstruction: false
