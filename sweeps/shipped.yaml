# A shipped DS-RNN policy (issue "A researcher's own experiment", item 14): DS-RNN x TGRF x ORCA,
# seed 3 (seeds 0-2 are Table I's, whose weights are not kept), the cpu preset, into its own
# folder (not a campaign row). Ship it with
#   python -m crowdrl.pretrained --export results/shipped/table1/dsrnn-tgrf-orca-s3 dsrnn-tgrf-orca-s3
#   python -m crowdrl.run -m --config-dir sweeps --config-name shipped
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: table1
results_dir: results/shipped

hydra:
  sweeper:
    params:
      method: dsrnn
      reward: tgrf
      humans: orca
      seed: 3
