# python -m crowdrl.run [group=option ...] [key=value ...]   (add -m for a grid)
# Groups mirror the code: method/ (crowdrl.methods), reward/ (crowdrl.rewards), humans/ and env/
# (crowdrl.sim), train/ (crowdrl.train), eval/ (crowdrl.evaluate). Schemas: crowdrl/config.py.
defaults:
  - config_schema
  - method: constvel
  - reward: tgrf
  - humans: orca
  - env: default
  - train: demo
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
