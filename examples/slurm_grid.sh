#!/usr/bin/env bash
# Table I on a Slurm cluster: one job per run (submitit), the paper's budget on GPUs.
#   bash examples/slurm_grid.sh                          # submit (set PARTITION)
#   LAUNCHER=submitit_local bash examples/slurm_grid.sh train=smoke ...   # try it locally
# Finished runs are skipped and interrupted ones resume, so the same command continues a grid
# after a time limit; results land in results/paper_<train>/table1, then crowdrl-report.
set -euo pipefail
LAUNCHER=${LAUNCHER:-submitit_slurm}
args=(-m --config-dir sweeps --config-name table1 "hydra/launcher=${LAUNCHER}")
if [[ ${LAUNCHER} == submitit_slurm ]]; then
  args+=(train=paper device=cuda "hydra.launcher.partition=${PARTITION:?set PARTITION}"
         hydra.launcher.gpus_per_node=1 hydra.launcher.cpus_per_task=4
         hydra.launcher.timeout_min=2880)
fi
python -m crowdrl.run "${args[@]}" "$@"
