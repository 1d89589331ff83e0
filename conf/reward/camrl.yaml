# Generated from crowdrl.rewards.PRESETS (preset 'camrl'); tests/test_config.py checks they agree.
name: camrl
r_goal: 10.0
r_col: -20.0
r_timeout: 0.0
d_disc: 0.25
disc_shape: linear
disc_amplitude: code
w_disc: 0.25
mu_disc: 0.0
sigma_disc: 0.2
disc_factor: 10.0
danger_zone: warning
zone_speed_gain: 0.5
zone_sector: true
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
provenance: 'reconstruction: CAM-RL (Samsani et al. 2023 [31]) reward not retrievable;
  speed-dependent warning zones after [29]-[30]: reach 0.25 + 0.5 |v_h| m beyond the
  human''s surface in a heading sector of angle 11pi/6 exp(-1.4 |v_h|) + pi/6, linear
  penalty 10 * dt * intrusion depth, CN++ terminal rewards, k_pot 2, [13]''s r_pred'
is_reconstruction: true
