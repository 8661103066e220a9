#!/usr/bin/env bash
# Time-to-gait runs on the GPU machine: named training jobs, side by side or one
# after the other, each for a wall-clock budget, keeping the policy of every
# evaluation so that `eval.track --all-steps` (run anywhere afterwards) finds the
# first checkpoint that walks and its `wall/seconds` (compile included).
#
#   OUT=out/gpu SECONDS_EACH=450 MODE=parallel JOBS="ppo ppo_priv sac" bash benchmarks/gpu_train.sh
#   OUT=out/gpu SECONDS_EACH=280 MODE=sequential JOBS="sac ppo" NUM_TIMESTEPS=20000000 \
#     EVAL_EVERY=250000 bash benchmarks/gpu_train.sh     # clean time-to-gait timings
#
# MODE=parallel shares one GPU between the jobs (each gets 1/n of its memory):
# their wall times then carry that caveat; MODE=sequential gives clean timings.
# Writes $OUT/<job>.log and $OUT/<job>.tgz (config, metrics, policy checkpoints).
# EXTRA_ARGS (flags added to every job's command) and RUNS (run directories' parent,
# default /tmp/runs) let two invocations run variants side by side; MEM_FRACTION then
# sets each one's share of GPU memory.
set -u
OUT=${OUT:-out/gpu}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1
budget=${SECONDS_EACH:-450}
mode=${MODE:-parallel}
jobs_list=${JOBS:-"ppo sac"}
n=$(echo "$jobs_list" | wc -w)
runs=${RUNS:-/tmp/runs}
extra=${EXTRA_ARGS:-}
if [ -n "${MEM_FRACTION:-}" ]; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=$MEM_FRACTION
elif [ "$mode" = parallel ]; then
  export XLA_PYTHON_CLIENT_MEM_FRACTION=$(python3 -c "print(round(0.9 / $n, 2))")
fi
# PPO evaluates (and keeps a checkpoint) every NUM_TIMESTEPS / num_evals steps: a
# smaller NUM_TIMESTEPS resolves time to gait finer; the timeout ends the run anyway.
common=(--keep_checkpoints 60 --num_timesteps "${NUM_TIMESTEPS:-200000000}")
eval_every=${EVAL_EVERY:-1000000}  # off-policy evaluation interval, env steps
ppo=(python3 -m train.ppo --preset fast --num_envs 4096 --agent.num_evals=40)
offp=(--preset fast --num_envs 2048 --eval_every "$eval_every" --no-checkpoint-buffer)
sac=(python3 -m train.sac "${offp[@]}")
cmd_for() {
  case $1 in
    ppo) echo "${ppo[*]}" ;;
    ppo_priv) echo "${ppo[*]} --env.privileged_critic=True" ;;
    sac) echo "${sac[*]}" ;;
    sac_priv) echo "${sac[*]} --env.privileged_critic=True" ;;
    sac_alpha) echo "${sac[*]} --agent.alpha=0.005" ;;  # Table 2's fixed entropy coefficient
    td3) echo "python3 -m train.td3 ${offp[*]}" ;;
    ddpg) echo "python3 -m train.ddpg ${offp[*]}" ;;
    *) echo "unknown job $1" >&2; return 1 ;;
  esac
}
run_job() {
  local job=$1 cmd
  cmd=$(cmd_for "$job") || return
  echo "[$job] $cmd $extra ${common[*]}" > "$OUT/$job.log"
  # SIGINT: the trainers write a final checkpoint on Ctrl-C.
  timeout -s INT -k 30 "$budget" $cmd $extra "${common[@]}" --out "$runs/$job" >> "$OUT/$job.log" 2>&1
  (cd "$runs" && tar czf "$OUT/$job.tgz" --exclude='*/state' "$job/config.json" \
      "$job/metrics.jsonl" "$job/checkpoints")
}
nvidia-smi -L || true
mkdir -p "$runs"
if [ "$mode" = parallel ]; then
  for job in $jobs_list; do run_job "$job" & done
  wait
else
  for job in $jobs_list; do run_job "$job"; done
fi
nvidia-smi --query-gpu=name,memory.used --format=csv || true
