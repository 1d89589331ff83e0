# Claim 3 under the paper's own training profile (docs/analysis-plan.md 2.2): Truth + HH Attn x
# {liu, TGRF} x ORCA x seeds 0-2, train=paper (paper net, 16 envs x 30 steps, lr 4e-5 constant,
# 5 epochs x 2 minibatches) for 2 M env-steps, a checkpoint every 417 updates (0.2 M env-steps).
#   python -m crowdrl.run -m --config-dir sweeps --config-name claim3_paper [device=cuda]
defaults:
  - config
  - override /train: paper
  - override /eval: default
  - _self_

sweep: table1
results_dir: results/paper_profile

hydra:
  sweeper:
    params:
      method: truth
      reward: liu,tgrf
      humans: orca
      seed: 0,1,2
      train.total_env_steps: 2000000
      train.checkpoint_series_every: 417
