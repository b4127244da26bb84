#!/usr/bin/env bash
# SAC screens (issue 13, session 24) on a screened variant's reward, SAC seeds given (100/101: never reported
# seeds), as every earlier screen: bicql --threads 1 sac --task T --steps STEPS --eval-every 10000 --seed S
# --reward R --reward-scaling non-negative. Rerun to resume (and to extend: a larger STEPS resumes the same run).
#   sac.sh TASK VARIANT STEPS SEED...
set -euo pipefail
B=${BICQL:-scripts/bicql}
D=${OUT:?OUT: the screen-variants.sh folder}
task=$1 v=$2 steps=$3; shift 3
for seed in "$@"; do
  run="$D/sac-$task-$v-s$seed"
  if [ -f "$run/evals.csv" ] && [ "$(tail -n 1 "$run/evals.csv" | cut -d, -f1)" = "$steps" ]; then continue; fi
  r=(); [ -d "$run/checkpoints" ] && r=(--resume)
  "$B" --threads 1 sac --quiet --task "$task" --steps "$steps" --eval-every 10000 --seed "$seed" \
    --reward "$D/$task-10traj-seed0-$v/reward" --reward-scaling non-negative --out "$run" "${r[@]}"
  echo "$task $v seed $seed: $(tail -n 1 "$run/evals.csv" | cut -d, -f1,2)"
done
