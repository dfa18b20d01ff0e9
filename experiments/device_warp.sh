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
#   joins the parts into the site folder, then per backend (one process each, so the compile time
#   is the backend's): experiments/bench_env.py with per-element δ, `exact` and `fast`, Ant and
#   Hopper at 256 and 1 024 envs (BACKENDS, default "warp jax"); then warp's float32 one-decision parity against Gymnasium and its
#   per-element timestep (tests/test_backend.py) on the GPU.
# Afterwards, here:  git reset -q -- experiments/results  and drop the exclude line.
# Results land under $OUT as they are made (warp.tgz, rewritten after every step).
set -u
stage=${1:?stage 1 or 2}
R=/tmp/warp_study; mkdir -p "$R" /tmp/site
pack() { tar -czf "$OUT/warp.tgz" -C /tmp warp_study; }
nvidia-smi -L > "$R/gpu_$stage.txt" 2>&1
if [ "$stage" = 1 ]; then
  [ -d /tmp/site/mujoco ] || tar -C /tmp/site -xJf .whl/leaner/site.tar.xz
  ls -la .whl/warp1 > "$R/parts_1.txt"; pack
  [ "${STAGE1_BENCH:-1}" = 1 ] || exit 0  # STAGE1_BENCH=0: only unpack and keep the part
  timeout -s INT -k 20 "${ENV_S:-240}" python experiments/bench_env.py --envs ant --physics exact \
    --batch-sizes 256 --variants per_element --min-seconds 2 --linesearch scan while while_active \
    --out "$R/env_ant_linesearch.json" > "$R/env_ant_linesearch.log" 2>&1
  echo "rc=$?" >> "$R/env_ant_linesearch.log"; pack
  exit 0
fi
[ -f .whl/warp1/part ] || { echo "part 1 is gone: the machine was not the warm one of call 1" | tee "$R/error.txt"; pack; exit 3; }
[ -d /tmp/site/warp ] || cat .whl/warp1/part .whl/warp2/part | tar -C /tmp/site -xJ
python -c "import warp; print('warp', warp.config.version)" > "$R/warp_import.txt" 2>&1; pack
for backend in ${BACKENDS:-warp jax}; do
  timeout -s INT -k 20 "${BENCH_S:-150}" python experiments/bench_env.py --envs ant hopper \
    --physics exact fast --backends "$backend" --batch-sizes 256 1024 --variants per_element \
    --min-seconds 2 --out "$R/env_$backend.json" > "$R/env_$backend.log" 2>&1
  echo "rc=$?" >> "$R/env_$backend.log"; pack
done
timeout -s INT -k 20 "${TEST_S:-120}" python -m pytest -q -p no:cacheprovider tests/test_backend.py \
  -k "parity or per_element" > "$R/tests.log" 2>&1
echo "rc=$?" >> "$R/tests.log"; pack
