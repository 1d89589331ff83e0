# A policy that sees walls (issue #30 item 6): circular crossing with static obstacles
# (env.scenario=circular_crossing_obstacles), a 32-ray lidar, TGRF + the obstacle term r_obst;
# Const vel + HH Attn with the lidar branch (constvel_lidar) beside the same net without it
# (constvel: same env and reward, the lidar observation unread), cpu budget. Each run is then
# evaluated on the obstacle scene, the obstacle-free circle crossing, the corridor and the
# doorway (eval.grid, grid.csv in its folder).
#   python -m crowdrl.run -m --config-dir sweeps --config-name obstacles
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: circle_obstacles
results_dir: results/obstacles

env:
  scenario: circular_crossing_obstacles
  lidar_rays: 32

reward:
  extra_terms: [r_obst]

eval:
  grid:
    - scenario=circular_crossing_obstacles,circle_crossing,corridor,doorway

hydra:
  sweeper:
    params:
      method: constvel_lidar,constvel
      reward: tgrf
      humans: orca
      seed: 0
