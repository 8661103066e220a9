#!/usr/bin/env bash
# Several seeds of one trainer on one GPU in one device call, for "does it learn to walk,
# 3 seeds" (not for time-to-walk: the runs share the card). The first seed starts alone;
# the others start STAGGER seconds later, then all share the card until the budget ends.
# They do not load the first one's executables from the compile cache (measured, fifteenth
# session: every seed compiled init_fn and train_chunk afresh): the domain-randomized
# models, drawn from the seed when the env is wrapped, are constants of the programs, so
# each seed's programs differ; the stagger only keeps the compiles apart. Everything comes
# back in two files (a device call returns at most 8): $OUT/<job>_seeds.tgz (each seed's
# config, metrics and policy checkpoints, as benchmarks/gpu_train.sh packs them) and
# $OUT/<job>_seeds.log (the logs).
#   OUT=out/gpu JOB=td3 SEEDS="0 1 2" SECONDS_TOTAL=530 bash benchmarks/gpu_seeds.sh
# Afterwards, on any machine: python -m eval.track RUN --all-steps ... for each seed.
set -u
OUT=${OUT:-out/gpu}
JOB=${JOB:-td3}
SEEDS=${SEEDS:-"0 1 2"}
total=${SECONDS_TOTAL:-530}
stagger=${STAGGER:-150}
export VKHEX_COMPILE_CACHE=${VKHEX_COMPILE_CACHE:-/tmp/vkcache}
mkdir -p "$OUT"
n=$(echo $SEEDS | wc -w)
work=/tmp/seeds_$JOB
mkdir -p "$work"
first=1
for s in $SEEDS; do
  budget=$total; [ $first = 1 ] || budget=$(( total - stagger ))
  ( OUT=$work/out$s RUNS=$work/runs$s MODE=sequential JOBS=$JOB SECONDS_EACH=$budget \
      MEM_FRACTION=$(python3 -c "print(round(0.9 / $n, 3))") EXTRA_ARGS="--seed $s" \
      bash benchmarks/gpu_train.sh > "$work/train$s.log" 2>&1 ) &
  if [ $first = 1 ]; then first=0; sleep "$stagger"; fi
done
wait
(cd "$work" && for s in $SEEDS; do mkdir -p "pack/seed$s" && tar xzf "out$s/$JOB.tgz" -C "pack/seed$s"; done \
  && tar czf "$OUT/${JOB}_seeds.tgz" -C pack .)
for s in $SEEDS; do echo "=== seed $s"; cat "$work/out$s/$JOB.log"; done > "$OUT/${JOB}_seeds.log"
nvidia-smi --query-gpu=name,memory.used --format=csv || true
