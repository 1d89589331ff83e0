method:
  name: gst
  velocity: previous
  gst_weights: orca
  budget_factor: 1.0
reward:
  r_goal: 10.0
  r_col: -10.0
  r_timeout: 0.0
  d_disc: 0.5
  disc_shape: linear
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
  provenance: 'published: the ''previous paper'' reward of JinnnK/TGRF (reward.danger_zone_type=''future'',
    README.md:67-69) with its shared config: crowd_nav/configs/config.py:31-32,47
    (r_goal 10, r_col -10, discomfort_dist 0.5); crowd_sim/envs/crowd_sim_var_num.py:509-510,565-571
    (danger d_min < 0.5 in training, r_disc 10 * (d_min - 0.5) * dt), :573-580 (r_pot
    1.5 * dD, shared with ''gaussian''), :586-596 (r_spin, r_back); crowd_sim_pred.py:224-236
    and rl/vec_env/vec_pretext_normalize.py:148-183 (r_pred r_col / 2^(k+1))'
  is_reconstruction: false
  name: liu_fork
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
  occlusion: false
  lidar_rays: 0
  lidar_range: 5.0
  lidar_humans: false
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
  checkpoint_series_at: 0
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
  grid: []
seed: 5
device: cpu
results_dir: results/paper_cpu
sweep: table1
report: false
logger: csv
plugins: []
