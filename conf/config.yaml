# python -m crowdrl.run [group=option ...] [key=value ...]   (add -m for a grid)
# Groups mirror the code: method (crowdrl.methods.METHODS), reward (crowdrl.rewards.PRESETS) and
# train (crowdrl.train.TRAIN_PRESETS) are defined in Python and registered by
# crowdrl.config.register_configs; humans/, env/ (crowdrl.sim) and eval/ (crowdrl.evaluate) are
# the YAML files here. Schemas: crowdrl/config.py. Add options of your own with --config-dir.
defaults:
  - config_schema
  - method: constvel
  - reward: tgrf
  - humans: orca
  - env: default
  - train: demo
  - optional train_env: ${train}  # train=demo: a 6-human crowd (train_env/demo.yaml)
  - eval: quick
  - _self_
  - override hydra/job_logging: disabled

seed: 0
device: cpu
results_dir: results
sweep: default
report: true

hydra:
  output_subdir: null
  run:
    dir: .  # crowdrl.run creates and checks the run directory itself (nothing else is written)
  sweep:
    dir: ${results_dir}/${sweep}
    subdir: ${crowdrl_run_name:}  # = crowdrl.config.run_name
  job:
    chdir: false
  callbacks:
    report:
      _target_: crowdrl.run.ReportCallback
