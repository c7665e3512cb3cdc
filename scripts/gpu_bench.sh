#!/usr/bin/env bash
# One-command GPU benchmark of the NRD rollout (about 5 minutes on one GPU; nothing else is needed).
#
#   OUT=bench-gpu bash scripts/gpu_bench.sh
#
# Needs an environment with a CUDA build of torch and this project installed (`pip install -e .`);
# ABSTRACTOR overrides the command. Measures, for the paper's 8-layer / 8-head / 256-wide HMMWV
# configuration (rotary positions, so that it streams from a KV cache) at 2,048 envs and k = 16, and
# for the default model: streaming vs recompute, fp32 and bf16, with the streaming step replayed as a
# CUDA graph. The paper reports 175k passes/s for its model on one GPU. JSON results land in $OUT.
set -euo pipefail
OUT=${OUT:-bench-gpu}
A=${ABSTRACTOR:-.venv/bin/abstractor}
mkdir -p "$OUT"
nvidia-smi --query-gpu=name,memory.total --format=csv | tee "$OUT/gpu.txt"
common=(--device cuda --no-env --no-backend --cuda-graph --seconds 2)
for dtype in float32 bfloat16; do
  "$A" bench specs/hmmwv.yaml -p paper -o model.params.position=rope "${common[@]}" --dtype "$dtype" \
    --batch 2048,16384 --context 16,128 --json "$OUT/paper-$dtype.json" | tee "$OUT/paper-$dtype.txt"
  "$A" bench specs/hmmwv.yaml "${common[@]}" --dtype "$dtype" \
    --batch 2048,16384,65536 --context 8,16,128 --json "$OUT/default-$dtype.json" | tee "$OUT/default-$dtype.txt"
done
