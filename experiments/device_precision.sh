#!/usr/bin/env bash
# One GPU call (about 6 minutes): the physics' matmul precision on the GPU itself.
#   1. experiments/tf32_physics.py --on-device: test_parity's one-decision check and the
#      per-element check on this GPU, with the physics' products at `highest` (float32, the
#      default) and at `default` (JAX's: TF32 inputs on Ampere and later), no emulation.
#   2. experiments/bench_env.py, per-element δ, both precisions: what float32 costs
#      (Ant `exact` at 256, the default command's env; Hopper and Walker2d `fast` at 1 024 and 256).
# Results under $OUT/precision.tgz, rewritten after each step.
# Run from the repository root after unpacking the site pack (see README, Throughput).
set -u
R=/tmp/precision; mkdir -p "$R"
nvidia-smi -L > "$R/gpu.txt" 2>&1
pack() { tar -czf "$OUT/precision.tgz" -C /tmp precision; }
# Each case is a process of its own compiling two programs (about a minute each on a GPU), so by
# default only Walker2d, the env TF32 moved most in the CPU emulation (TF32_ENVS to add others).
timeout -s INT -k 20 "${PARITY_S:-300}" python experiments/tf32_physics.py --on-device \
  --envs ${TF32_ENVS:-walker2d} --out "$R/tf32_physics_gpu.json" > "$R/tf32_physics_gpu.log" 2>&1
echo "rc=$?" >> "$R/tf32_physics_gpu.log"; pack
for case in ${ENV_CASES:-ant:exact:256 hopper:fast:1024 walker2d:fast:256}; do
  IFS=: read -r env physics batch <<< "$case"
  timeout -s INT -k 20 "${ENV_S:-120}" python experiments/bench_env.py --envs "$env" --physics "$physics" \
    --batch-sizes "$batch" --variants per_element --min-seconds 2 --matmul-precisions highest default \
    --out "$R/env_${env}_${physics}.json" > "$R/env_${env}_${physics}.log" 2>&1
  echo "rc=$?" >> "$R/env_${env}_${physics}.log"; pack
done
