#!/usr/bin/env bash
# Issue 13's GPU figures, each part under ~3 minutes of device time. Run from the repo root
# on the CUDA host with the wheels installed in /tmp/site (../shared/gpu/wheels.sh, with
# WHEELS_EXTRA="playground==0.2.0 lxml tqdm" for the Go1 parts). Writes to $OUT.
#   bash benchmarks/gpu_speed.sh go1 4096     # vkhex (committed, Euler + 2 / 6) beside Go1
#   bash benchmarks/gpu_speed.sh go1 16384    # ... 16384 envs
#   bash benchmarks/gpu_speed.sh startup cold # train.ppo --preset fast 4096 envs: first step, cold
#   bash benchmarks/gpu_speed.sh startup warm # ... and warm (the next call, same machine)
#   RUNS=cold,warm bash benchmarks/gpu_speed.sh startup cold   # both in one call
set -euo pipefail
part=${1:?usage: gpu_speed.sh go1 ENVS | startup cold|warm}
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
python3 -c "import jax; print(jax.__version__, jax.devices())"
case "$part" in
  go1)
    n=${2:?envs}
    # Go1's visual meshes are not in the wheel; they have no contacts (contype = conaffinity
    # = 0): strip them and stub the menagerie folder, as benchmarks/go1_venv.sh does.
    SP=$(python3 -c "import mujoco_playground, os; print(os.path.dirname(mujoco_playground.__file__))")
    sed -i '/<mesh /d; /mesh="/d' "$SP"/_src/locomotion/go1/xmls/*.xml
    mkdir -p "$SP"/external_deps/mujoco_menagerie/unitree_go1/assets
    # An env step is a decision (35 ticks): one call of 20 steps x 4096 envs took 3-11 s
    # per vkhex variant on an H100 (2026-12-22), so a round of 5 variants ~80 s and the
    # 320 s limit ended that run after round 1. 4 steps per call, 2 calls, 3 rounds.
    timeout "${LIMIT:-280}" python3 -m benchmarks.physics_settings --checks interleaved \
      --variants "${VARIANTS:-before,euler_iter2_ls6}" --go1 --batch-sizes "$n" \
      --rounds 3 --calls 2 --unroll 4 --json "$OUT/physics_go1_$n.json" 2>&1 | tee "$OUT/physics_go1_$n.log"
    ;;
  startup)
    # cold: an empty cache; warm (a later call on the same, still warm, machine): the
    # cache the cold call left in $CACHE.
    which=${2:?cold or warm}
    CACHE=${CACHE:-/tmp/vkhex-gpu-compile-cache}
    [ "$which" = cold ] && rm -rf "$CACHE"
    timeout 175 python3 -m benchmarks.startup --algorithm ppo --runs "${RUNS:-$which}" --timeout 165 \
      --cache-dir "$CACHE" --json "$OUT/startup_ppo_gpu_$which.json" \
      -- --preset fast --num_envs 4096 2>&1 | tee "$OUT/startup_ppo_gpu_$which.log"
    ;;
esac
