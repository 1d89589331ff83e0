# Table I of the paper: 5 methods x {TGRF, without TGRF (liu = [13] with CN++ constants)} x ORCA
# humans x 3 seeds, each with its checkpoint series (the paper's Table statistic). Every choice
# is the reference's: const vel from the previous observation's velocity, GST's r_pred post-move,
# ORCA-trained GST, spawn clearance = the reward's d_disc, DS-RNN at 2x the budget.
#   CPU (this library's CPU profile):  python -m crowdrl.run -m --config-dir sweeps --config-name table1
#   paper budget on Slurm:             ... --config-name table1 train=paper hydra/launcher=submitit_slurm device=cuda
# Results: results/paper_<train preset>/table1/ (table1_fork, fig8 add rows to the same folder).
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
      method: dsrnn,nopred,constvel,truth,gst
      reward: tgrf,liu
      humans: orca
      seed: 0,1,2
