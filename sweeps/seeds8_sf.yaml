# Decisive verdicts (docs/analysis-plan.md section 1): seeds 3-7 of the SF Tier-1 groups, GST (the
# ORCA-trained weights, as Table II) x {TGRF, liu}, into Table II's folder beside seeds 0-2.
#   python -m crowdrl.run -m --config-dir sweeps --config-name seeds8_sf
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: table2
results_dir: results/paper_${train.name}

hydra:
  sweeper:
    params:
      method: gst
      reward: tgrf,liu
      humans: sf
      seed: 3,4,5,6,7
