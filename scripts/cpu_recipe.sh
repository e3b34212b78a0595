#!/usr/bin/env bash
# Issue 7, reduced for a 2-core CPU with no GPU: stage-0 teacher data, LoRA on smollm2-135m for a
# fixed step budget, then a held-out test evaluation. Every figure it produces is labelled CPU-reduced.
#   bash scripts/cpu_recipe.sh     # OUT=runs/cpu_recipe; STEPS, EVAL_EPISODES to resize
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-runs/cpu_recipe}
STEPS=${STEPS:-100}
EVAL_EPISODES=${EVAL_EPISODES:-4}
[ -x .venv/bin/asciivla ] || bash scripts/setup_venv.sh
mkdir -p "$OUT"
start=$(date +%s)
.venv/bin/asciivla generate --out "$OUT/data" --split train --stage 0 \
  --mix simple=400,complex=100,blocked=100,narrow=100,undefined=100 --no-rgb --no-progress
.venv/bin/asciivla train --model smollm2-135m --data "$OUT/data" --out "$OUT/adapter" --max-steps "$STEPS" \
  --batch-size 4 --lr 5e-4 --warmup-steps 10 --lora-r 8 --lora-alpha 16 --save-steps 25 --save-total-limit 2 --no-progress
train_done=$(date +%s)
.venv/bin/asciivla eval --policy "hf:$OUT/adapter" --episodes-per-regime "$EVAL_EPISODES" --split test \
  --batch-size 20 --out "$OUT/eval_test"
end=$(date +%s)
printf 'train_wall_s=%s\neval_wall_s=%s\ntotal_wall_s=%s\ncpu=%s x %s\n' "$((train_done-start))" "$((end-train_done))" \
  "$((end-start))" "$(nproc)" "$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)" | tee "$OUT/timing.txt"
