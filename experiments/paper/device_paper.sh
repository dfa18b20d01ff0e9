#!/usr/bin/env bash
# One GPU call (under 10 minutes): ENV's three modes at the paper's scale (3 seeds vmapped × 256 envs,
# 1M decisions per seed, fast physics unless PHYSICS says otherwise), one process per mode, all three at once on the one GPU (the
# learner at this batch is latency-bound, so the processes fill each other's gaps). Each process
# gets a third of the GPU memory. Each mode's log lands under $OUT/logs as it is written, its results
# in $OUT/<mode>.tgz when it ends; at the end one --collect-only writes the committed files of all
# the modes into $OUT/res.tgz ($OUT takes 8 files at most). COLLECT=0 leaves that last step to
# the machine the archives come back to (train_modes.py --collect-only names the card the runs
# trained on), which saves the call about 20 s. EVAL: chunks of 78 x 256 env steps between evaluations (each late one
# costs about a minute at this scale with three processes, so the default is 25: 0.5M and 1M).
# Run from the repository root with the wheels installed (experiments/device_site.sh packed them;
# deleted, in git before e742cbc):
#   ENV=hopper bash experiments/paper/device_paper.sh      (TAG: gpu_<card>_$SUFFIX, SUFFIX=paper by default)
#   ENV=ant MODES=mdp PHYSICS=exact SUFFIX=exact EVAL=50 TRAIN_S=555 MINUTES=8 COLLECT=0 bash experiments/paper/device_paper.sh
# SERIAL=1 runs the modes one after another, each under TRAIN_S and MINUTES of its own: on an H100
# two processes at once ran 7 s per chunk each against 2.2 s for one alone (Ant, exact), so two
# modes in turn finish sooner than together.
set -u
ENV=${ENV:-hopper}
CARD=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1 | grep -oiE "h100|h200|a100|l40s|b200" | tr "[:upper:]" "[:lower:]")
TAG=${TAG:-gpu_${CARD:-unknown}_${SUFFIX:-paper}}; TRAIN_S=${TRAIN_S:-500}; MINUTES=${MINUTES:-6.5}
MODES=${MODES:-"mdp ctc constrained"}; EVAL=${EVAL:-25}; COLLECT=${COLLECT:-1}; PHYSICS=${PHYSICS:-fast}
SERIAL=${SERIAL:-0}
# LEARNER: the learner's options of every run: SAC's hyperparameters (the paper's), or e.g.
# "--recipe paper" or "--recipe fast" (the GPU default of train.py).
read -r -a LEARNER <<< "${LEARNER:---recipe sac}"
# The budget, 998 400 = 50 whole chunks of 78 x 256, is what the committed runs trained when
# the budget was rounded down to whole chunks; a budget of 1M now also runs a last short chunk.
COMMON=(--env "$ENV" --num-seeds 3 --num-envs 256 --physics "$PHYSICS" --total-env-steps 998400
        --iterations-per-chunk 78 --updates-per-step 32 --eval-every-env-steps "$((EVAL * 78 * 256))" --tag "$TAG" --log-dir /tmp/runs
        "${LEARNER[@]}")
mkdir -p /tmp/res "$OUT/logs"
nvidia-smi -L > "$OUT/logs/gpu.txt" 2>&1
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.3
run_mode() {
  timeout -s INT -k 20 "$TRAIN_S" python experiments/paper/train_modes.py "${COMMON[@]}" --modes "$1" \
    --max-minutes "$MINUTES" --checkpoint-every 0 --out "/tmp/res_$1" --no-progress \
    > "$OUT/logs/$1.log" 2>&1
  echo "$1 rc=$?" >> "$OUT/logs/$1.log"
  tar -czf "$OUT/$1.tgz" -C /tmp "res_$1" $(cd /tmp && ls "runs/$ENV-$TAG-$1"/*.json* \
    "runs/$ENV-$TAG-$1"/policy.msgpack 2>/dev/null)
}
for mode in $MODES; do
  if [ "$SERIAL" = 1 ]; then run_mode "$mode"; else run_mode "$mode" & fi
done
wait
[ "$COLLECT" = 1 ] || exit 0
# shellcheck disable=SC2086
python experiments/paper/train_modes.py "${COMMON[@]}" --modes $MODES --out /tmp/res --collect-only \
  > /tmp/res/collect.log 2>&1
tar -czf "$OUT/res.tgz" -C /tmp res
