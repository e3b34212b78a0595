#!/usr/bin/env bash
# One training increment of the shipped CPU controller (issue "cpu-controller"): fresh teacher data,
# continue the committed adapter for a time budget with the fast engine (probes every N steps), a
# held-out closed-loop eval, then ship the adapter with its ledger row in models/$NAME/README.md.
#
#   BLOCK=1 MINUTES=90 bash scripts/cpu_increment.sh
#
# BLOCK: seed block of the fresh teacher data (generate --stage BLOCK: blocks never share seeds; the
#        first increment trained on block 0).
# Once the model reaches states worth relabelling, the next increments are DAgger stages:
#   asciivla dagger --engine fast --profile sparse --init-adapter models/$NAME --model smollm2-135m ...
# Everything lands under runs/increment_$BLOCK; nothing outside the repository is needed afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=${NAME:-smollm2-135m-ascii}
BLOCK=${BLOCK:-1}
MINUTES=${MINUTES:-90}
EVAL_EPISODES=${EVAL_EPISODES:-50}
LR=${LR:-1e-3}
OUT=${OUT:-runs/increment_$BLOCK}
HW=${HW:-"$(nproc)-core $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), no GPU"}
[ -x .venv/bin/asciivla ] || bash scripts/setup_venv.sh
mkdir -p "$OUT"
INIT=()
[ -f "models/$NAME/adapter_model.safetensors" ] && INIT=(--init-adapter "models/$NAME")
.venv/bin/asciivla generate --out "$OUT/data" --split train --stage "$BLOCK" --no-rgb --workers 2
.venv/bin/asciivla train --engine fast --model smollm2-135m --data "$OUT/data" --out "$OUT/run" "${INIT[@]}" \
  --profile sparse --batch-size 4 --lr "$LR" --lora-r 8 --lora-alpha 16 --lora-dropout 0 --schedule constant \
  --warmup-steps 10 --probe-every 200 --max-minutes "$MINUTES" --no-progress
.venv/bin/asciivla eval --policy "hf:$OUT/run" --episodes-per-regime "$EVAL_EPISODES" --split test \
  --batch-size 50 --out "$OUT/eval"
.venv/bin/python scripts/ship_adapter.py "$OUT/run" "$OUT/eval" "$NAME" --stage "0 (seed block $BLOCK)" \
  --hardware "$HW" --command "BLOCK=$BLOCK MINUTES=$MINUTES bash scripts/cpu_increment.sh"
