#!/usr/bin/env bash
# Issue 60's comparison in device calls of under 10 minutes: a contextual-Δ policy and specialists
# at single Δs, each run SEEDS seeds vmapped on the same budget of env steps (STEPS), bounded by
# TRAIN_S of wall clock. Each run's config.json and policy.msgpack (all that saved.load needs) come
# back under $OUT/<run name>/, so the sweep can run wherever they land:
#   PART=contextual ENV=hopper RANGE="0.004 0.016" bash experiments/paper/device_contextual.sh
#   PART=specialists ENV=hopper SPECIALISTS="0.004 0.008 0.016" bash experiments/paper/device_contextual.sh
#   python experiments/paper/contextual.py --contextual OUT/contextual --specialists OUT/spec_* \
#       --targets 0.003 0.004 0.0057 0.008 0.0113 0.016 0.02
# OPTIONS: more train.py options for every run (the recipe's defaults otherwise). WORK: run dirs (/tmp).
set -u
WORK=${WORK:-/tmp}; ENV=${ENV:-hopper}; PART=${PART:-contextual}; SEEDS=${SEEDS:-3}
STEPS=${STEPS:-600000}; TRAIN_S=${TRAIN_S:-270}; RANGE=${RANGE:-"0.004 0.016"}
SPECIALISTS=${SPECIALISTS:-"0.004 0.008 0.016"}
read -r -a EXTRA <<< "${OPTIONS:-}"
mkdir -p "$OUT"
nvidia-smi -L > "$OUT/gpu.txt" 2>&1
one() {  # one run: NAME, then its own train.py options
  local name=$1; shift
  timeout -s INT -k 20 "$TRAIN_S" python train.py --env "$ENV" --num-seeds "$SEEDS" \
    --total-env-steps "$STEPS" --log-dir "$WORK/contextual_runs" --run-name "$name" --no-progress \
    --checkpoint-every 0 "$@" ${EXTRA[@]:+"${EXTRA[@]}"} > "$OUT/$name.log" 2>&1
  echo "$name rc=$?" >> "$OUT/$name.log"
  mkdir -p "$OUT/$name"
  cp "$WORK/contextual_runs/$name/config.json" "$WORK/contextual_runs/$name/policy.msgpack" "$OUT/$name/" 2>/dev/null
}
if [ "$PART" = contextual ]; then
  read -r -a R <<< "$RANGE"
  one contextual --target-decision-dt-range "${R[@]}"
else
  for target in $SPECIALISTS; do one "spec_$target" --target-decision-dt "$target"; done
fi
exit 0
