# The fair tuning (docs/analysis-plan.md section 1.6): Const vel + HH Attn, ORCA, the cpu preset
# at lr 1e-3 (linear decay, 5 epochs), seeds 0-2, validation curve every 25 updates on cases
# 100000-100099. Candidate folder results/tuning/lr1e-3_lin_e5 (TGRF's runs there are issue #12's).
#   python -m crowdrl.run -m --config-dir sweeps --config-name tune_lr1e-3
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: lr1e-3_lin_e5
results_dir: results/tuning

hydra:
  sweeper:
    params:
      method: constvel
      reward: liu,liu_fork
      humans: orca
      seed: 0,1,2
      train.lr: 0.001
      train.eval_every: 25
      train.eval_case_offset: 100000
      train.eval_intrusion: false
