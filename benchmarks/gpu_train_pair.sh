#!/usr/bin/env bash
# PPO (4096 envs) and SAC (2048 envs) side by side on ONE GPU, each for a fixed
# wall-clock budget. Both are step-latency bound at these batch sizes (the env
# throughput table shows the GPU far from saturated below 16k envs), so running
# them together costs each little; the time-to-gait figures carry that caveat.
#   OUT=... SECONDS_EACH=480 bash benchmarks/gpu_train_pair.sh
set -u
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.4
budget=${SECONDS_EACH:-480}
timeout "$budget" python3 -m train.ppo --preset fast --num_envs 4096 --num_timesteps 40000000 \
    --agent.num_evals=12 --env.episode_length=500 --out /tmp/gpu_ppo > "$OUT/ppo.log" 2>&1 &
timeout "$budget" python3 -m train.sac --preset fast --num_envs 2048 --num_timesteps 40000000 \
    --eval_every 2000000 --env.episode_length=500 --no-checkpoint-buffer --out /tmp/gpu_sac \
    > "$OUT/sac.log" 2>&1 &
wait
for run in gpu_ppo gpu_sac; do
  (cd /tmp && tar czf "$OUT/$run.tgz" --exclude='*/state' "$run/config.json" "$run/metrics.jsonl" \
      "$run/checkpoints")
done
nvidia-smi --query-gpu=name,memory.used --format=csv || true
