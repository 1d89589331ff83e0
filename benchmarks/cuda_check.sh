#!/usr/bin/env bash
# The GPU check (issue #28): tests on the device, simulator / GST / PPO throughput and a 1 M
# env-step train=paper run with its SR, as one JSON document on stdout (benchmarks/cuda_check.py).
#   bash benchmarks/cuda_check.sh [--json OUT]      # on a GPU machine, ~10 minutes
#   bash benchmarks/cuda_check.sh --dry-run          # the same stages on the CPU, tiny (CI)
# Exit status 0 only if every stage passed.
set -euo pipefail
cd "$(dirname "$0")/.."
exec "${PYTHON:-python}" benchmarks/cuda_check.py "$@"
