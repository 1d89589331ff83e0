# Table II of the paper: DS-RNN, No pred, Const vel, GST x {TGRF, liu} x social-force humans x 3
# seeds. GST runs with the ORCA-trained weights, as the reference (it ships no SF-trained GST);
# crowdrl's own SF GST is the labelled extra row of table2_sfgst.
#   python -m crowdrl.run -m --config-dir sweeps --config-name table2 [train=paper hydra/launcher=submitit_slurm]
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
      method: dsrnn,nopred,constvel,gst
      reward: tgrf,liu
      humans: sf
      seed: 0,1,2
