#!/usr/bin/env bash
# The GPU path on one NVIDIA GPU, within about 8 minutes: CUDA tests, SAC and PPO on PickCube-v1 (ManiSkill GPU
# backend) to eval success_once >= 0.9, and one JSON line with both training wall times and their ratio.
# See scripts/gpu_check.py for what is measured and how.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
if ! "$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)'; then
  echo "gpu-check: no CUDA device visible to torch; this check needs one NVIDIA GPU" >&2
  exit 2
fi
exec "$PY" scripts/gpu_check.py "$@"
