# Sensitivity of Table I's "Without TGRF" rows to which "[13]" the authors ran: Const vel and GST
# x liu_fork (the TGRF fork's own "previous paper" constants: r_col -10, d_disc 0.5, k_pot 1.5)
# x ORCA x 3 seeds, into Table I's folder (labelled rows beside liu's).
#   python -m crowdrl.run -m --config-dir sweeps --config-name table1_fork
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
      reward: liu_fork
      humans: orca
      seed: 0,1,2
