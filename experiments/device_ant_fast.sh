#!/usr/bin/env bash
# One GPU call (about 9 minutes): Ant constrained with fast physics, 3 seeds vmapped, then the
# trained policies under exact physics (policy transfer). Everything lands under $OUT as it is made.
# Run from the repository root after unpacking .whl/site.tar.xz (see README, Throughput).
# 998 400 = 50 whole chunks of 78 x 256, the budget the committed run trained (1M rounded down to
# whole chunks, as budgets then were). MJX's scan line search, as auto ran on a GPU then.
set -u
TRAIN_S=${TRAIN_S:-330}; TRANSFER_S=${TRANSFER_S:-220}; MINUTES=${MINUTES:-3}
mkdir -p "$OUT/res"
nvidia-smi -L > "$OUT/gpu.txt" 2>&1
timeout -s INT -k 20 "$TRAIN_S" python experiments/train_modes.py --env ant --modes constrained \
  --num-seeds 3 --num-envs 256 --physics fast --linesearch scan --total-env-steps 998400 --iterations-per-chunk 78 \
  --updates-per-step 32 --eval-every 15 --max-minutes "$MINUTES" --checkpoint-every 0 --tag gpu_fast \
  --out "$OUT/res" --log-dir /tmp/runs --no-progress > "$OUT/train.log" 2>&1
echo "train rc=$?" >> "$OUT/train.log"
for d in /tmp/runs/*; do mkdir -p "$OUT/runs/$(basename "$d")"; cp "$d"/*.json* "$d"/*.msgpack "$OUT/runs/$(basename "$d")/" 2>/dev/null; done
python experiments/train_modes.py --env ant --modes constrained --num-seeds 3 --num-envs 256 --physics fast --linesearch scan \
  --total-env-steps 998400 --iterations-per-chunk 78 --updates-per-step 32 --eval-every 15 --tag gpu_fast \
  --out "$OUT/res" --log-dir /tmp/runs --collect-only >> "$OUT/train.log" 2>&1
timeout -s INT -k 20 "$TRANSFER_S" python experiments/policy_transfer.py --env ant --tag gpu_fast \
  --results "$OUT/res" --simulators exact --episodes 8 --out "$OUT/res/policy_transfer_ant_gpu_fast.json" \
  > "$OUT/transfer.log" 2>&1
echo "transfer rc=$?" >> "$OUT/transfer.log"
