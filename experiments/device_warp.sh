#!/usr/bin/env bash
# The MuJoCo Warp study on a GPU, in two calls back to back on one warm machine (the warp-lang pack
# is larger than one call carries; experiments/device_site.sh --warp makes its two parts).
#
# Here, before the calls: take the committed results out of the tree that travels (they stay on disk;
# the index gets them back afterwards), so that the tree is about 1 MiB:
#   echo /experiments/results/ >> .git/info/exclude && git rm -r -q --cached experiments/results
# Call 1, carry [".whl/leaner", ".whl/warp1"]:  bash experiments/device_warp.sh 1
#   unpacks our site pack and keeps the first part; then MJX's JAX backend on Ant `exact` at 256
#   envs under each line-search loop (as device_flags.sh's env step), so the call is useful alone.
#   (Any call that unpacks .whl/leaner into /tmp/site and carries .whl/warp1 serves as call 1, e.g.
#   experiments/device_flags.sh with the same carry: stage 2 needs only those two on the machine;
#   STAGE1_BENCH=0 skips the benchmark.)
# Call 2, at once, carry [".whl/warp2"]:  bash experiments/device_warp.sh 2
#   joins the parts into the site folder, then the steps in STEPS (below): warp's tests on the GPU,
#   the default Ant command on warp, and per backend (one process each, so the compile time is the
#   backend's) experiments/bench_env.py with per-element δ, `exact` and `fast`, Ant and Hopper at
#   256 and 1 024 envs (BACKENDS, default "warp jax").
# Afterwards, here:  git reset -q -- experiments/results  and drop the exclude line.
# Results land under $OUT as they are made (warp.tgz, rewritten after every step).
set -u
stage=${1:?stage 1 or 2}
# WARP_TMP (default /tmp) holds the site folder and the results; WHL (default .whl) the carried packs.
WARP_TMP=${WARP_TMP:-/tmp}; WHL=${WHL:-.whl}; SITE=$WARP_TMP/site; R=$WARP_TMP/warp_study; mkdir -p "$R" "$SITE"
pack() { tar -czf "$OUT/warp.tgz" -C "$WARP_TMP" warp_study; }
nvidia-smi -L > "$R/gpu_$stage.txt" 2>&1
if [ "$stage" = 1 ]; then
  [ -d "$SITE/mujoco" ] || tar -C "$SITE" -xJf "$WHL/leaner/site.tar.xz"
  ls -la "$WHL/warp1" > "$R/parts_1.txt"; pack
  [ "${STAGE1_BENCH:-1}" = 1 ] || exit 0  # STAGE1_BENCH=0: only unpack and keep the part
  timeout -s INT -k 20 "${ENV_S:-240}" python experiments/bench_env.py --envs ant --physics exact \
    --batch-sizes 256 --variants per_element --min-seconds 2 --linesearch scan while while_active \
    --out "$R/env_ant_linesearch.json" > "$R/env_ant_linesearch.log" 2>&1
  echo "rc=$?" >> "$R/env_ant_linesearch.log"; pack
  exit 0
fi
STEPS=${STEPS:-tests train bench}
for step in $STEPS; do  # a misspelt step stops the call before anything runs
  case $step in tests|train|bench) ;; *) echo "unknown step $step (tests, train, bench)" >&2; exit 2 ;; esac
done
[ -f "$WHL/warp1/part" ] || { echo "part 1 is gone: the machine was not the warm one of call 1" | tee "$R/error.txt"; pack; exit 3; }
[ -d "$SITE/warp" ] || cat "$WHL/warp1/part" "$WHL/warp2/part" | tar -C "$SITE" -xJ
python -c "import warp; print('warp', warp.config.version)" > "$R/warp_import.txt" 2>&1; pack
# STEPS picks and orders stage 2's steps (default: all three, the cheapest first):
#   tests  warp's float32 one-decision parity against Gymnasium and its per-element timestep against
#          the JAX backend (tests/test_backend.py), on the GPU
#   train  the default Ant command on warp (`python train.py --env ant --num-envs 256 --backend
#          warp`) through experiments/responsiveness.py, interrupted after INTERRUPT_S seconds of
#          training: compile, first progress, each training call's env steps/s, exit after Ctrl-C
#   bench  experiments/bench_env.py per backend in BACKENDS
for step in $STEPS; do
  case $step in
    tests)
      timeout -s INT -k 20 "${TEST_S:-120}" python -m pytest -q -p no:cacheprovider tests/test_backend.py \
        -k "parity or per_element" > "$R/tests.log" 2>&1
      echo "rc=$?" >> "$R/tests.log" ;;
    train)
      timeout -s INT -k 20 "${TRAIN_S:-170}" python experiments/responsiveness.py \
        --interrupt-after "${INTERRUPT_S:-60}" --timeout 150 --out "$R/responsiveness_ant_warp.json" \
        -- --env ant --num-envs 256 --backend warp > "$R/train.log" 2>&1
      echo "rc=$?" >> "$R/train.log" ;;
    bench)
      for backend in ${BACKENDS:-warp jax}; do
        timeout -s INT -k 20 "${BENCH_S:-150}" python experiments/bench_env.py --envs ant hopper \
          --physics exact fast --backends "$backend" --batch-sizes 256 1024 --variants per_element \
          --min-seconds 2 --out "$R/env_$backend.json" > "$R/env_$backend.log" 2>&1
        echo "rc=$?" >> "$R/env_$backend.log"; pack
      done ;;
  esac
  pack
done
