#!/usr/bin/env bash
# Builds, checks and times the GPU pipeline in one go on a CUDA machine whose asset cache was copied to
# .device-cache. Writes bench_gpu.json and a log under $1 (default: bench-out).
set -uo pipefail
out=${1:-bench-out}
mkdir -p "$out"
export MYODEX_WARP_CACHE=$PWD/.device-cache PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv | tee "$out/gpu.txt"
python -m myodex_warp info airplane-fly1 --json | tee "$out/info.json"
python -m myodex_warp bench --device cuda --sizes 1024 4096 8192 16384 --steps 50 --warmup 3 \
  --out "$out/bench_gpu.json" 2>&1 | grep -v "^Module" | tee "$out/bench.log"
