# The fair tuning (docs/analysis-plan.md section 1.6): Const vel + HH Attn, ORCA, the cpu preset
# at lr 5e-4 (linear decay, 5 epochs), seeds 0-2, validation curve every 25 updates on cases
# 100000-100099. Candidate folder results/tuning/lr5e-4_lin_e5.
#   python -m crowdrl.run -m --config-dir sweeps --config-name tune_lr5e-4
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: lr5e-4_lin_e5
results_dir: results/tuning

hydra:
  sweeper:
    params:
      method: constvel
      reward: tgrf,liu,liu_fork
      humans: orca
      seed: 0,1,2
      train.lr: 0.0005
      train.eval_every: 25
      train.eval_case_offset: 100000
      train.eval_intrusion: false
