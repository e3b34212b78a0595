#!/usr/bin/env bash
# One training increment of the shipped CPU controller (issue "cpu-controller"): fresh teacher data,
# continue the committed adapter for a time budget with the fast engine (probes every N steps), then the
# choice on val: the new run and the shipped default in closed loop on the same val seeds, paired
# (asciivla compare). It stops there. Shipping is a decision taken on those val figures:
#
#   BLOCK=33 MINUTES=90 bash scripts/cpu_increment.sh          # data, training, the val comparison
#   SHIP=1 BLOCK=33 bash scripts/cpu_increment.sh               # then: the test row, measured once, and ship
#
# A rerun skips what is done (the data, a finished run, the val evals) and resumes an interrupted run.
# BLOCK: seed block of the fresh teacher data (generate --stage BLOCK: blocks never share seeds; the
#        first increment trained on block 0).
# Once the model reaches states worth relabelling, the next increments are DAgger stages:
#   asciivla dagger --engine fast --profile slots-facts --teacher via --init-adapter models/$NAME --model smollm2-135m ...
# (increment 10 was one: asciivla dagger-collect, then train on the mixture; models/$NAME/README.md)
# Everything lands under runs/increment_$BLOCK; nothing outside the repository is needed afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
NAME=${NAME:-smollm2-135m-ascii}
BLOCK=${BLOCK:-33}  # blocks 0-32 are used (the model cards' ledgers and docs/results.md: increments 1-16)
MINUTES=${MINUTES:-90}
EVAL_EPISODES=${EVAL_EPISODES:-50}
LR=${LR:-5e-4}
STEPS=${STEPS:-$((MINUTES * 20))}  # cosine decay over the steps the budget allows (~3 s per batch of 8 here)
MIX=${MIX:-simple=2500,complex=3500,blocked=2500,narrow=2500,undefined=4000}  # increment 5's decision mix
LATER=${LATER:-0.35}               # share of the rows after an episode's first step (--later-steps)
OUT=${OUT:-runs/increment_$BLOCK}
HW=${HW:-"$(nproc)-core $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), no GPU"}
[ -x .venv/bin/asciivla ] || bash scripts/setup_venv.sh
# the prompt profile of the shipped adapter (its meta.json): a continued adapter keeps reading what it learnt
PROFILE=${PROFILE:-$(.venv/bin/python -c "import json, sys; print(json.load(open(sys.argv[1])).get('profile', 'paper'))" \
  "models/$NAME/meta.json" 2>/dev/null || echo slots-via)}
# the teacher whose labels that profile's data holds (the fast engine's probe picks the same one)
case "$PROFILE" in slots-via|slots-next|slots-goal) TEACHER=via ;; ways) TEACHER=ways ;; *) TEACHER=astar ;; esac
mkdir -p "$OUT"
INIT=()
[ -f "models/$NAME/adapter_model.safetensors" ] && INIT=(--init-adapter "models/$NAME")
[ -f "$OUT/data/.done" ] || {
  .venv/bin/asciivla generate --out "$OUT/data" --split train --stage "$BLOCK" --no-rgb --workers 2 --teacher "$TEACHER" ${MIX:+--mix "$MIX"}
  touch "$OUT/data/.done"
}
# a finished run keeps its adapter and no resume state (state.pt); an interrupted one resumes
if [ ! -f "$OUT/run/adapter_model.safetensors" ] || [ -f "$OUT/run/state.pt" ]; then
  .venv/bin/asciivla train --engine fast --model smollm2-135m --data "$OUT/data" --out "$OUT/run" "${INIT[@]}" \
    --profile "$PROFILE" --batch-size 8 --lr "$LR" --lora-r 16 --lora-alpha 32 --lora-dropout 0 --schedule cosine \
    --max-steps "$STEPS" --warmup-steps 10 --probe-every 250 --max-minutes "$MINUTES" --later-steps "$LATER" --no-progress
fi
# the choice, on val: the new run beside the shipped default, same code and machine, paired
[ -f "$OUT/val_new/metrics.json" ] || .venv/bin/asciivla eval --policy "hf:$OUT/run" \
  --episodes-per-regime "$EVAL_EPISODES" --split val --batch-size 50 --out "$OUT/val_new"
if [ -f "models/$NAME/adapter_model.safetensors" ]; then
  [ -f "$OUT/val_default/metrics.json" ] || .venv/bin/asciivla eval --policy "hf:models/$NAME" \
    --episodes-per-regime "$EVAL_EPISODES" --split val --batch-size 50 --out "$OUT/val_default"
  .venv/bin/asciivla compare --runs "$OUT/val_default" "$OUT/val_new" --names default new
fi
if [ "${SHIP:-0}" != 1 ]; then
  echo "cpu_increment: val comparison above (and in $OUT/val_*); to measure the test row once and ship $OUT/run" \
       "as models/$NAME: SHIP=1 BLOCK=$BLOCK bash scripts/cpu_increment.sh"
  exit 0
fi
# the reported row: test seeds, once per shipped increment
[ -f "$OUT/eval/metrics.json" ] || .venv/bin/asciivla eval --policy "hf:$OUT/run" \
  --episodes-per-regime "$EVAL_EPISODES" --split test --batch-size 50 --out "$OUT/eval"
.venv/bin/python scripts/ship_adapter.py "$OUT/run" "$OUT/eval" "$NAME" --stage "0 (seed block $BLOCK)" \
  --hardware "$HW" --command "BLOCK=$BLOCK MINUTES=$MINUTES LR=$LR STEPS=$STEPS MIX=$MIX LATER=$LATER PROFILE=$PROFILE bash scripts/cpu_increment.sh"
