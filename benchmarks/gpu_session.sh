#!/usr/bin/env bash
# The GPU measurements of the closing notes, in two parts that each fit one 10-minute
# device call. Writes figures to $OUT (default out/gpu).
#   bash benchmarks/gpu_session.sh ppo   # env throughput table + PPO (4096 envs) + its tracking
#   bash benchmarks/gpu_session.sh sac   # SAC (2048 envs) + its tracking
set -u
mode=${1:?usage: gpu_session.sh ppo|sac}
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
nvidia-smi -L || true
python3 -c "import jax; print(jax.__version__, jax.devices())"
start=$(date +%s)
stamp() { echo "[$(( $(date +%s) - start )) s] $*"; }
pack() {  # config, metrics and policy checkpoints only (no optimizer / replay state)
  local run=$1 name=$2
  (cd "$(dirname "$run")" && tar czf "$OUT/$name.tgz" --exclude='*/state' "$(basename "$run")/config.json" \
      "$(basename "$run")/metrics.jsonl" "$(basename "$run")/checkpoints")
}
if [ "$mode" = ppo ]; then
  stamp throughput
  timeout 200 python3 -m benchmarks.env_throughput --batch-sizes 1024,4096,16384 --steps 60 \
      --json "$OUT/env_gpu.json" > "$OUT/env_gpu.log" 2>&1
  stamp ppo
  timeout "${TRAIN_SECONDS:-230}" python3 -m train.ppo --preset fast --num_envs 4096 \
      --num_timesteps 30000000 --out /tmp/gpu_ppo > "$OUT/ppo.log" 2>&1
  stamp track
  timeout 100 python3 -m eval.track /tmp/gpu_ppo --seeds 0,1 --randomize --json "$OUT/ppo_track.json" \
      >> "$OUT/ppo.log" 2>&1
  pack /tmp/gpu_ppo ppo_run
else
  stamp sac
  timeout "${TRAIN_SECONDS:-330}" python3 -m train.sac --preset fast --num_envs 2048 \
      --num_timesteps 30000000 --no-checkpoint-buffer --out /tmp/gpu_sac > "$OUT/sac.log" 2>&1
  stamp track
  timeout 100 python3 -m eval.track /tmp/gpu_sac --seeds 0,1 --randomize --json "$OUT/sac_track.json" \
      >> "$OUT/sac.log" 2>&1
  pack /tmp/gpu_sac sac_run
fi
stamp done
