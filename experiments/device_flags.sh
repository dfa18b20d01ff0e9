#!/usr/bin/env bash
# One GPU call (about 7 minutes): does XLA:GPU's command-buffer (CUDA graph) lowering of while loops
# take the launch latency out of the learner and of `exact` physics? The same benchmarks run once per
# XLA_FLAGS setting below, each in its own process (XLA reads the flags once, at backend start):
#   default      XLA's defaults (the image's jax 0.11.2)
#   cb_off       --xla_gpu_enable_command_buffer=  (no command buffers: is the default using them?)
#   cb_while     --xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL  (loops and conds recorded too)
#   cb_unroll    cb_while and --xla_gpu_command_buffer_unroll_loops=true  (known trip counts unrolled
#                into the graph)
#   cublas       --xla_gpu_enable_triton_gemm=false  (the matrix products through cuBLAS, not XLA's
#                Triton GEMM fusions: at batch 256 every product is a 3-6 us kernel of its own)
#   cublaslt     cublas and --xla_gpu_enable_cublaslt=true  (cuBLASLt, which can fuse the bias and
#                activation epilogue into the product)
# First device profiles under XLA's defaults, of the learner (experiments/profile_learner.py: kernels
# per gradient step) and of Ant's `exact` step at 256 envs (experiments/profile_env.py: kernels per
# decision); the profiler runs command buffers op by op, so its wall time is not the benchmark's.
# Then the benchmarks: experiments/bench_learner.py (ours vs Brax, G = 64) and
# experiments/bench_env.py (per-element δ: Ant `exact` at batch 256, the default command's env;
# Hopper `fast` at 1 024), each with MJX's line-search loops in LINESEARCH (envs/mjx_linesearch.py:
# scan, MJX's own; while, ending once converged; while_active, not waiting for finished elements;
# closed_form, the exact minimizer along the search with no loop, not bitwise the others).
# Results in $OUT/flags.tgz and $OUT/profile.tgz,
# rewritten after each step.
# Run from the repository root after unpacking the site pack (see README, Throughput).
# PROFILE, ENV_PROFILE, SETTINGS (learner benchmark) and ENV_SETTINGS name the settings each step
# runs (" ": skip the step); PROFILE_WHICH names the learners profiled (ours and brax unless set).
set -u
declare -A FLAGS=(
  [default]=""
  [cb_off]="--xla_gpu_enable_command_buffer="
  [cb_while]="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
  [cb_unroll]="--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_command_buffer_unroll_loops=true"
  [cublas]="--xla_gpu_enable_triton_gemm=false"
  [cublaslt]="--xla_gpu_enable_triton_gemm=false --xla_gpu_enable_cublaslt=true"
)
SETTINGS=${SETTINGS:-"default cb_while cb_unroll cb_off"}
ENV_SETTINGS=${ENV_SETTINGS:-"default cb_while"}
PROFILE=${PROFILE:-default}
ENV_PROFILE=${ENV_PROFILE:-default}
ENV_CASES=${ENV_CASES:-"ant:exact:256 hopper:fast:1024"}  # env:physics:batch
LINESEARCH=${LINESEARCH:-"scan while while_active closed_form"}
R=/tmp/flags; mkdir -p "$R"
nvidia-smi -L > "$R/gpu.txt" 2>&1
# $OUT takes 8 files: everything goes into two archives, rewritten after every step.
pack() { tar -czf "$OUT/flags.tgz" -C /tmp flags; }
# Traces keep only the Perfetto file (the rest is large and unread), and none above 12 MB.
pack_profiles() {
  find /tmp/prof -name "*.xplane.pb" -delete; find /tmp/prof -name "vm.trace.json.gz" -delete
  find /tmp/prof -name "perfetto_trace.json.gz" -size +12M -delete
  tar -czf "$OUT/profile.tgz" -C /tmp prof; pack
}
for s in $PROFILE; do
  XLA_FLAGS="${FLAGS[$s]}" timeout -s INT -k 20 "${PROFILE_S:-90}" python experiments/profile_learner.py \
    --which ${PROFILE_WHICH:-ours brax} --updates-per-step 64 --calls 3 --out "/tmp/prof/$s" \
    > "$R/profile_$s.log" 2>&1
  echo "rc=$?" >> "$R/profile_$s.log"; pack_profiles
done
# The default command's env, profiled the same way (experiments/profile_env.py): kernels per decision.
for s in $ENV_PROFILE; do
  XLA_FLAGS="${FLAGS[$s]}" timeout -s INT -k 20 "${PROFILE_S:-150}" python experiments/profile_env.py \
    --env ant --physics exact --batch 256 --out "/tmp/prof/env_$s" > "$R/profile_env_$s.log" 2>&1
  echo "rc=$?" >> "$R/profile_env_$s.log"; pack_profiles
done
for s in $SETTINGS; do
  XLA_FLAGS="${FLAGS[$s]}" timeout -s INT -k 20 "${LEARNER_S:-90}" python experiments/bench_learner.py \
    --updates-per-step 64 --min-seconds 3 --which ours brax --out "$R/learner_$s.json" \
    > "$R/learner_$s.log" 2>&1
  echo "rc=$?" >> "$R/learner_$s.log"; pack
done
for s in $ENV_SETTINGS; do
  for case in $ENV_CASES; do
    IFS=: read -r env physics batch <<< "$case"
    XLA_FLAGS="${FLAGS[$s]}" timeout -s INT -k 20 "${ENV_S:-100}" python experiments/bench_env.py \
      --envs "$env" --physics "$physics" --batch-sizes "$batch" --variants per_element --min-seconds 2 \
      --linesearch $LINESEARCH \
      --out "$R/env_${env}_${physics}_$s.json" > "$R/env_${env}_${physics}_$s.log" 2>&1
    echo "rc=$?" >> "$R/env_${env}_${physics}_$s.log"; pack
  done
done
