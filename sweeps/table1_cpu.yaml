# The reduced-budget sweep of docs/results.md: the user's grid (GST, Truth, Const vel x {TGRF, liu})
# x ORCA x 2 seeds, CPU profile cut to 7e5 env-steps per run (7% of the paper's 1e7), one thread
# per run. ~12 CPU-hours on this 2-core machine; run two at a time with hydra/launcher=joblib.
#   python -m crowdrl.run -m --config-dir sweeps --config-name table1_cpu
# The documented runs predate the native scenario and GST kernels: with CROWDRL_SCENARIO_NATIVE=0
# CROWDRL_GST_NATIVE=0 they are reproduced exactly (with the kernels on: the same statistics,
# other individual episodes; see "Native CPU backends" in docs/design.md). They also predate the
# reference defaults of the reproduction protocol: to rerun them as they were, add
# method.velocity=latest reward.r_pred_timing=pre_move env.spawn_clearance=0.25 (the const vel
# runs are then named constvel+latest-...).
defaults:
  - config
  - override /train: cpu
  - override /eval: default
  - _self_

sweep: table1_cpu

train:
  total_env_steps: 700000
  num_envs: 64  # the cpu preset had 64 envs when these runs were made (it has 128 since)
  threads: 1

hydra:
  sweeper:
    params:
      method: gst,truth,constvel
      reward: tgrf,liu
      humans: orca
      seed: 0,1
