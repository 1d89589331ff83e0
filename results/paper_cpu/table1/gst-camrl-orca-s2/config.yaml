method:
  name: gst
  velocity: previous
  gst_weights: orca
  budget_factor: 1.0
reward:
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
    speed-dependent warning zones after [29]-[30]: reach 0.25 + 0.5 |v_h| m beyond
    the human''s surface in a heading sector of angle 11pi/6 exp(-1.4 |v_h|) + pi/6,
    linear penalty 10 * dt * intrusion depth, CN++ terminal rewards, k_pot 2, [13]''s
    r_pred'
  is_reconstruction: true
  name: camrl
humans:
  model: orca
env:
  name: default
  kinematics: holonomic
  scenario: circle_crossing
  num_humans: 20
  sensor_range: 5.0
  fov: 6.283185307179586
  time_limit: 50.0
  timeout: reference
  step_order: reference
  robot_visible: false
  randomize_attributes: true
  random_goal_changing: true
  goal_change_chance: 0.5
  start_noise: reference
  spawn_clearance: -1.0
train:
  total_env_steps: 2000000
  num_envs: 128
  rollout_len: 30
  lr: 0.001
  adam_eps: 1.0e-05
  lr_schedule: linear
  clip: 0.2
  clip_value: true
  value_coef: 0.5
  entropy_coef: 0.0
  max_grad_norm: 0.5
  gamma: 0.99
  gae_lambda: 0.95
  epochs: 5
  minibatches: 4
  normalize_advantage: true
  timeout: terminal
  net_size: small
  checkpoint_every: 50
  checkpoint_series: 11
  checkpoint_series_every: 0
  log_every: 5
  eval_every: 0
  eval_cases: 100
  eval_batch: 100
  eval_case_offset: 0
  eval_intrusion: true
  threads: 1
  progress: true
  name: cpu
eval:
  num_cases: 500
  batch_size: 100
seed: 2
device: cpu
results_dir: results/paper_cpu
sweep: table1
report: false
logger: csv
plugins: []
