#!/usr/bin/env bash
# On a machine with a CUDA GPU: the CUDA paths' checks, then the benchmark's GPU rows
# (FlowNetS@64 compact and full: eager, CUDA graphs, the default configuration's step),
# in under 5 minutes. Writes under $OUT (default outputs/gpu): gpu.txt, tests.txt,
# bench.txt and bench_inference.csv. Needs the project installed (make install).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-outputs/gpu}
PY=${PYTHON:-.venv/bin/python}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
"$PY" -c "import torch; assert torch.cuda.is_available(), 'torch sees no CUDA GPU'; print(torch.__version__, torch.cuda.get_device_name())" | tee -a "$OUT/gpu.txt"
"$PY" -m pytest -q -p no:cacheprovider tests/test_cuda.py 2>&1 | tee "$OUT/tests.txt"
timeout 240 "$PY" benchmarks/bench_inference.py --quick --gpu-only --backbones flownets \
    --sizes 64 --modes eager_fp32,cudagraphs,default --csv "$OUT/bench_inference.csv" \
    2>&1 | tee "$OUT/bench.txt"
