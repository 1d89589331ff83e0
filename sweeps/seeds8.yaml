# Decisive verdicts (docs/analysis-plan.md section 1): seeds 3-7 of the ORCA Tier-1 groups, Const
# vel and GST x {TGRF, liu, liu_fork}, into Table I's folder beside seeds 0-2 (n = 8 per group).
#   python -m crowdrl.run -m --config-dir sweeps --config-name seeds8
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: table1
results_dir: results/paper_${train.name}

hydra:
  sweeper:
    params:
      method: constvel,gst
      reward: tgrf,liu,liu_fork
      humans: orca
      seed: 3,4,5,6,7
