#!/usr/bin/env bash
# One GPU call (under 8 minutes): what the learner's flat_params (2026-12-22) gives on the card, and
# the default Ant command at today's defaults (float32 physics products).
#   1. experiments/bench_learner.py: ours (flat_params), ours_sim_flat (the same learner with the
#      trees in the loop) and Brax's SAC update, G = 64, called in turn (the learner goal: 1.5x).
#   2. experiments/bench_train.py: Hopper `fast`, N = 1 024, G = 16, ours against Brax (the
#      end-to-end goal: 1.2x for one seed).
#   3. experiments/responsiveness.py: `python train.py --env ant --num-envs 256` (`exact`, float32
#      products), interrupted after INTERRUPT_S seconds of training (the goal: >= 10 000 env steps/s).
#   4. (STEPS=profile, not in the default) experiments/profile_learner.py: device time and kernels
#      per gradient step of ours, ours_sim_flat and Brax's update. On one H200 (2026-12-23) flat_params
#      gave 1.11x Brax against 1.06x for the trees, 4 % for a fifth fewer kernels, so the next
#      question is where the step's device time goes now.
#   5. (STEPS=async, not in the default) bench_learner.py as in 1 with --calls-per-sync 8: eight calls
#      in flight per wait. On one H200 (2026-12-24) the profiler put our step at 99.7 us of device
#      time and the benchmark, waiting for every call, at 134 us (Brax 139.8 and 155): whether the
#      rest is the host's work per call (the state's 165 leaves against Brax's 86) or idle time
#      inside the loop. (On one H200, 2026-12-24: ours 1.27x Brax with the calls overlapped, against
#      1.16x waiting for each: mostly the host's work per call.)
#   6. (STEPS=seeds4, not in the default) bench_train.py, Hopper `fast`, N = 1 024, G = 64: ours with
#      4 seeds vmapped against Brax's one seed (the per-GPU goal: 3x; 2.95x on one H200, 2026-12-17,
#      with that day's learner, before flat_params), one invocation, so both rates come from the same machine.
# Each step writes its JSON and log straight under $OUT as it runs; STEPS picks some of them.
# Run from the repository root after unpacking the site pack (see README, Throughput).
set -u
nvidia-smi -L > "$OUT/gpu.txt" 2>&1
for step in ${STEPS:-learner train ant}; do
  case $step in
    learner) timeout -s INT -k 20 "${LEARNER_S:-130}" python experiments/bench_learner.py \
               --which ours ours_sim_flat brax --updates-per-step 64 --min-seconds 3 \
               --out "$OUT/bench_learner.json" > "$OUT/learner.log" 2>&1 ;;
    train) timeout -s INT -k 20 "${TRAIN_S:-200}" python experiments/bench_train.py --envs hopper \
             --num-envs 1024 --physics fast --updates-per-step 16 --measure ours brax \
             --out "$OUT/bench_train_hopper.json" > "$OUT/train.log" 2>&1 ;;
    ant) timeout -s INT -k 20 "${ANT_S:-220}" python experiments/responsiveness.py \
           --interrupt-after "${INTERRUPT_S:-90}" --timeout 200 --out "$OUT/responsiveness_ant.json" \
           -- --env ant --num-envs 256 > "$OUT/ant.log" 2>&1 ;;
    profile) timeout -s INT -k 20 "${PROFILE_S:-150}" python experiments/profile_learner.py \
               --which ours ours_sim_flat brax --updates-per-step 64 --calls 3 --out /tmp/prof \
               > "$OUT/profile.log" 2>&1
             rc=$?; cp /tmp/prof/summary.json "$OUT/profile_learner.json" 2>/dev/null; (exit "$rc") ;;
    async) timeout -s INT -k 20 "${LEARNER_S:-130}" python experiments/bench_learner.py \
             --which ours brax --updates-per-step 64 --min-seconds 3 --calls-per-sync 8 \
             --out "$OUT/bench_learner_async.json" > "$OUT/async.log" 2>&1 ;;
    seeds4) timeout -s INT -k 20 "${SEEDS4_S:-200}" python experiments/bench_train.py --envs hopper \
              --num-envs 1024 --physics fast --num-seeds 4 --measure ours brax \
              --out "$OUT/bench_train_hopper_s4.json" > "$OUT/seeds4.log" 2>&1 ;;
    *) echo "unknown step $step (learner, train, ant, profile, async, seeds4)" >&2; exit 2 ;;
  esac
  echo "rc=$?" >> "$OUT/$step.log"
done
