#!/usr/bin/env bash
# One short GPU measurement of the four policies at the paper profile (see mbabench/bench/gpu_check.py):
# train step fp32 / bf16 / bf16+compile, peak GPU memory, predict latency and the MBA/base ratio,
# one 20-episode evaluation. About 8 minutes on one GPU.
#   bash scripts/gpu-check.sh            # on a GPU machine
#   bash scripts/gpu-check.sh --tiny     # CPU, smoke profile, seconds: checks the script itself
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ -x "$PY" ] || PY=python
source scripts/env.sh
exec "$PY" -m mbabench.bench.gpu_check "$@"
