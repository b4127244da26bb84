#!/usr/bin/env bash
# 100k-step SAC screens (issue 13, session 23) on a screened variant's reward, SAC seeds 100 and 101 (never reported
# seeds), as every earlier screen: bicql --threads 1 sac --task T --steps 100000 --eval-every 10000 --seed S
# --reward R --reward-scaling non-negative. Rerun to resume.   sac.sh TASK VARIANT...
set -euo pipefail
B=${BICQL:-scripts/bicql}
D=${OUT:?OUT: the screen-variants.sh folder}
task=$1; shift
for v in "$@"; do
  for seed in 100 101; do
    run="$D/sac-$task-$v-s$seed"
    [ -f "$run/summary.json" ] && continue
    r=(); [ -d "$run/checkpoints" ] && r=(--resume)
    "$B" --threads 1 sac --quiet --task "$task" --steps 100000 --eval-every 10000 --seed "$seed" \
      --reward "$D/$task-10traj-seed0-$v/reward" --reward-scaling non-negative --out "$run" "${r[@]}"
    echo "$task $v seed $seed: $(tail -n 1 "$run/evals.csv")"
  done
done
