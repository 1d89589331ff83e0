# The user's grid at smoke budget (tests): 2 methods x 2 rewards x 1 seed in well under a minute.
#   python -m crowdrl.run -m --config-dir sweeps --config-name smoke
defaults:
  - config
  - override /train: smoke
  - override /eval: quick
  - _self_

sweep: smoke
eval:
  num_cases: 8
  batch_size: 8
train:
  checkpoint_series: 3  # 3 kept checkpoints, each evaluated: the report's paper statistic

hydra:
  sweeper:
    params:
      method: constvel,nopred
      reward: tgrf,liu
      seed: 0
