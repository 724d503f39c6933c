#!/usr/bin/env bash
# For a session lent a GPU: the CUDA tests (tests/test_cuda.py), then the training
# speed of each network on it in float32 and bfloat16. Needs the project's
# dependencies importable there.
#
#   bash benchmarks/gpu_check.sh   # not yet run: no GPU has been lent to this project
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-python3}"
export PYTHONPATH="src:tests:${PYTHONPATH:-}" PYTHONUNBUFFERED=1
"$PY" -m pytest -q -p no:cacheprovider tests/test_cuda.py
"$PY" benchmarks/bench_train.py --device cuda --archs dsacpp,dsacstar,half \
  --sizes 640x480,320x240 --precisions fp32,bf16 --steps 20
