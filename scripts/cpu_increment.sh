#!/usr/bin/env bash
# One training increment of the shipped CPU controller (issue "cpu-controller"): fresh teacher data,
# continue the committed adapter for a time budget with the fast engine (probes every N steps), a
# held-out closed-loop eval, then ship the adapter with its ledger row in models/$NAME/README.md.
#
#   BLOCK=3 MINUTES=90 bash scripts/cpu_increment.sh
#
# BLOCK: seed block of the fresh teacher data (generate --stage BLOCK: blocks never share seeds; the
#        first increment trained on block 0).
# Once the model reaches states worth relabelling, the next increments are DAgger stages:
#   asciivla dagger --engine fast --profile blobs --init-adapter models/$NAME --model smollm2-135m ...
# Everything lands under runs/increment_$BLOCK; nothing outside the repository is needed afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=${NAME:-smollm2-135m-ascii}
BLOCK=${BLOCK:-3}  # blocks 0-2 are used: increment 1 trained on block 0, increment 2 on block 1, the detection mix on block 2
MINUTES=${MINUTES:-90}
EVAL_EPISODES=${EVAL_EPISODES:-50}
LR=${LR:-5e-4}
STEPS=${STEPS:-$((MINUTES * 20))}  # cosine decay over the steps the budget allows (~3 s per batch of 8 here)
MIX=${MIX:-}                       # e.g. simple=2000,complex=1000,blocked=3000,narrow=3000,undefined=3000
OUT=${OUT:-runs/increment_$BLOCK}
HW=${HW:-"$(nproc)-core $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), no GPU"}
[ -x .venv/bin/asciivla ] || bash scripts/setup_venv.sh
mkdir -p "$OUT"
INIT=()
[ -f "models/$NAME/adapter_model.safetensors" ] && INIT=(--init-adapter "models/$NAME")
.venv/bin/asciivla generate --out "$OUT/data" --split train --stage "$BLOCK" --no-rgb --workers 2 ${MIX:+--mix "$MIX"}
.venv/bin/asciivla train --engine fast --model smollm2-135m --data "$OUT/data" --out "$OUT/run" "${INIT[@]}" \
  --profile blobs --batch-size 8 --lr "$LR" --lora-r 16 --lora-alpha 32 --lora-dropout 0 --schedule cosine \
  --max-steps "$STEPS" --warmup-steps 10 --probe-every 150 --max-minutes "$MINUTES" --no-progress
.venv/bin/asciivla eval --policy "hf:$OUT/run" --episodes-per-regime "$EVAL_EPISODES" --split test \
  --batch-size 50 --out "$OUT/eval"
.venv/bin/python scripts/ship_adapter.py "$OUT/run" "$OUT/eval" "$NAME" --stage "0 (seed block $BLOCK)" \
  --hardware "$HW" --command "BLOCK=$BLOCK MINUTES=$MINUTES LR=$LR STEPS=$STEPS MIX=$MIX bash scripts/cpu_increment.sh"
