#!/usr/bin/env bash
# One GPU call (under 10 minutes) of the learning benchmark: bench_learning.py for each ENV x MODE in
# turn, seeds vmapped in one train.py process, each run bounded by MINUTES of training and TRAIN_S
# of wall clock (start-up and compilation included). After each run the benchmark's JSON, its
# curves and the run's log are copied under $OUT, so a call taken back mid-way keeps what finished.
# Run from the repository root with the wheels installed:
#   ENVS=hopper MODES="mdp constrained" bash experiments/benchmarks/device_learning.sh
#   ENVS=ant MODES=constrained LABEL=fast_256 OPTIONS="--num-envs 256" bash experiments/benchmarks/device_learning.sh
# RECIPE: train.py's recipe (fast by default); LABEL: the rows' recipe name (RECIPE unless given);
# OPTIONS: more train.py options, after the recipe's. WORK: where runs and results are made (/tmp).
set -u
WORK=${WORK:-/tmp}
ENVS=${ENVS:-hopper}; MODES=${MODES:-mdp}; SEEDS=${SEEDS:-3}; MINUTES=${MINUTES:-3.5}
TRAIN_S=${TRAIN_S:-280}; RECIPE=${RECIPE:-fast}; LABEL=${LABEL:-$RECIPE}
read -r -a EXTRA <<< "${OPTIONS:-}"
if [ "$LABEL" != "$RECIPE" ]; then EXTRA=(--recipe "$RECIPE" "${EXTRA[@]}"); fi
mkdir -p "$OUT"
nvidia-smi -L > "$OUT/gpu.txt" 2>&1
for env in $ENVS; do
  for mode in $MODES; do
    timeout -s INT -k 20 "$TRAIN_S" python experiments/benchmarks/bench_learning.py --recipe "$LABEL" \
      --envs "$env" --modes "$mode" --num-seeds "$SEEDS" --minutes "$MINUTES" \
      --log-dir "$WORK/runs/bench_learning" --out "$WORK/learning" ${EXTRA[@]:+-- "${EXTRA[@]}"} \
      > "$OUT/${LABEL}_${env}_${mode}.log" 2>&1
    echo "$env $mode rc=$?" >> "$OUT/${LABEL}_${env}_${mode}.log"
    cp "$WORK"/learning/learning_*.json "$WORK"/learning/learning_*_"$env".png "$OUT/" 2>/dev/null
  done
done
exit 0
