#!/usr/bin/env bash
# Issue 7 on one GPU (about 10 minutes on an H100): stage 0 + two DAgger stages of smollm2-135m,
# then the held-out test evaluation (200 episodes per regime). Results land in $OUT.
#   bash scripts/gpu_recipe.sh            # OUT=runs/gpu_recipe by default
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/gpu_recipe}
[ -x .venv/bin/asciivla ] || bash scripts/setup_venv.sh
mkdir -p "$OUT"
nvidia-smi -L | tee "$OUT/hardware.txt" || true
start=$(date +%s)
.venv/bin/asciivla dagger --preset gpu-small --model smollm2-135m --out "$OUT/dagger" 2>&1 | tee "$OUT/dagger.log"
last=$(ls -d "$OUT"/dagger/stage*/adapter | sort | tail -n 1)
.venv/bin/asciivla eval --policy "hf:$last" --episodes-per-regime 200 --split test --batch-size 128 \
  --out "$OUT/eval_test" 2>&1 | tee "$OUT/eval.log"
echo "wall_s=$(( $(date +%s) - start ))" | tee -a "$OUT/hardware.txt"
