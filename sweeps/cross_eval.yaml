# Trained with one crowd, tested with another (docs/analysis-plan.md section 3): Const vel + HH Attn
# x {TGRF, liu} x trained under {ORCA, SF} x seeds 20-22, each evaluated after training on every
# cell of eval.grid (grid.csv in its folder): test humans x scenario x robot visibility.
#   python -m crowdrl.run -m --config-dir sweeps --config-name cross_eval
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: runs
results_dir: results/cross_eval

eval:
  grid:
    - humans=orca,sf
    - scenario=circle_crossing,parallel_traffic,perpendicular_traffic,robot_crowding,crowd_navigation
    - env.robot_visible=false,true

hydra:
  sweeper:
    params:
      method: constvel
      reward: tgrf,liu
      humans: orca,sf
      seed: 20,21,22
