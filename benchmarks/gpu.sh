#!/usr/bin/env bash
# On a CUDA machine: the forecast and planner benchmarks on the GPU, then a slice of the
# `paper` preset (10 instances of each variant at N = 100, M = 500, H = 15) timed and
# extrapolated to the whole `competency reproduce --preset paper`. Run from the repository
# root after `make setup` (a CUDA build of torch 2.13 in .venv): `bash benchmarks/gpu.sh`.
# Everything it prints goes to benchmarks/gpu-<date>.log as well.
set -euo pipefail
PY=${PY:-.venv/bin/python}
LOG=benchmarks/gpu-$(date +%Y-%m-%d).log
"$PY" -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.cuda.get_device_name())" | tee "$LOG"
# nothing inside a forecast step waits on the GPU (CUDA's sync debug mode)
("$PY" -m pytest -q tests/test_forecast.py -k gpu_waits_on_nothing || true) | tee -a "$LOG"
"$PY" benchmarks/forecast.py --device cuda --instances 100 --samples 1000 | tee -a "$LOG"
"$PY" benchmarks/planner.py --device cuda --problems 1 100 3200 10000 | tee -a "$LOG"
# the planner's rollouts in bfloat16 (tensor cores), timed and checked against float32
"$PY" benchmarks/planner.py --device cuda --problems 3200 10000 --precision bfloat16 | tee -a "$LOG"
"$PY" benchmarks/paper_slice.py --device cuda --instances "${INSTANCES:-10}" --episodes 2000 \
    --precision "${PRECISION:-float32}" | tee -a "$LOG"
