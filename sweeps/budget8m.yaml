# Claim 1 at 4x the budget (docs/analysis-plan.md 2.1): Const vel + HH Attn x {TGRF, liu,
# liu_fork} x ORCA x seeds 0-2 with the cpu8m preset (the cpu preset's lr decay stretched over
# 8 M env-steps; the series of 11 plus the 2 M-step checkpoint). Fresh runs, never extensions.
#   python -m crowdrl.run -m --config-dir sweeps --config-name budget8m
defaults:
  - config
  - override /train: cpu8m
  - override /eval: default
  - _self_

sweep: table1
results_dir: results/paper_${train.name}

hydra:
  sweeper:
    params:
      method: constvel
      reward: tgrf,liu,liu_fork
      humans: orca
      seed: 0,1,2
