# Extra, labelled rows of Table I: Truth x liu_fork x ORCA x 3 seeds, into Table I's folder.
# The paper's Truth "Without TGRF" row collapses (5.5% mean SR); with the CN++ constants (liu)
# crowdrl's does not. This asks whether the TGRF fork's own "[13]" constants (r_col -10,
# d_disc 0.5, k_pot 1.5, r_pred -2.5) make it collapse. Not one of the issue's 66 runs.
#   python -m crowdrl.run -m --config-dir sweeps --config-name table1_fork_truth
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
      method: truth
      reward: liu_fork
      humans: orca
      seed: 0,1,2
