#!/usr/bin/env bash
# Extends a 100k screen to 400k env steps (the same run resumed: bicql sac --resume --steps 400000 with its reward
# and scaling again). Rerun to resume.   extend.sh TASK VARIANT SEED...
set -euo pipefail
D=${OUT:?OUT: the screen-variants.sh folder}
task=$1 v=$2; shift 2
for seed in "$@"; do
  run="$D/sac-$task-$v-s$seed"
  last=$(tail -n 1 "$run/evals.csv" | cut -d, -f1)
  [ "$last" = 400000 ] && continue
  "${BICQL:-scripts/bicql}" --threads 1 sac --quiet --task "$task" --seed "$seed" --resume --steps 400000 \
    --reward "$D/$task-10traj-seed0-$v/reward" --reward-scaling non-negative --out "$run"
  echo "$run: $(tail -n 1 "$run/evals.csv" | cut -d, -f1,2)"
done
