#!/usr/bin/env bash
# Issue 13, deliverable 5 (session 26): the paper preset's learner (the gated preset's learner, bit for bit,
# without the gate) with `reward_selection: audited_held_out_likelihood`, on the seed-0 demonstrations of each
# cell, then every outer iteration's reward audited with the full bank (`bicql irl --audit`), which also prints
# each iteration's scripted check and the iteration each rule chooses. Rerun to resume.
#
#   OUT=DIR docs/results/screening/selection/run.sh walker2d:10 halfcheetah:10 ant:10 hopper:10 walker2d:1 ...
#
# paper-audited-TASK.json: the seed-0 paper cell's irl_config.json (docs/results/TASK-10traj-default-seed0/)
# with the rule set. BICQL: the binary (default scripts/bicql). About 10 minutes of one core per cell.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../../../.." && pwd)"
B=${BICQL:-"$root/scripts/bicql"}
mkdir -p "${OUT:?set OUT, a folder outside the work tree}"
cd "$OUT"
for cell in "$@"; do
  t=${cell%%:*}; n=${cell##*:}
  d=demos-$t-$n.hdf5
  [ -f "$d" ] || "$B" --threads 1 dataset --task "$t" --episodes "$n" --seed 0 --out "$d"
  out=$t-${n}traj-seed0-paper-audited
  r=(--config "$here/paper-audited-$t.json"); [ -d "$out/checkpoints" ] && r=(--resume)
  "$B" --threads 1 irl "${r[@]}" --quiet --audit --data "$d" --task "$t" --out "$out" > "$out.log" 2>&1
  tail -n 1 "$out.log"
done
