# Fig. 8 of the paper: GST + HH Attn x {SCAN, CAM-RL} x ORCA x 3 seeds; the TGRF and liu curves
# are Table I's runs (same folder), so Fig. 8 shows all four. Curves come from each run's
# checkpoint series (checkpoint_evals.csv, 500 cases). SCAN and CAM-RL are reconstructions
# (docs/rewards.md); the report labels them so.
#   python -m crowdrl.run -m --config-dir sweeps --config-name fig8 [train=paper hydra/launcher=submitit_slurm]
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
      method: gst
      reward: scan,camrl
      humans: orca
      seed: 0,1,2
