#!/usr/bin/env bash
# Screening of the occupancy gate's slack (issue 13, session 21) on the kept paper-preset rewards
# (docs/results/*-default-seed0), by the audit and by what the reward pays along an episode (no agent
# is trained): regenerates each cell's demonstrations (the same seed and episodes as `bicql run`; on
# Ant from the expert the kept reward was learned from, docs/results/earlier-experts/ant-630k),
# gates the kept reward as the gated preset does (Ant: state-action pairs at width 1, the others:
# states at width 3) with slack 1 (the preset) and 2, and with the nearest-neighbour gate at the same
# features and width (variant `nn`, Markovian: no occupancy), and for each variant V writes into OUT:
#   OUT/<task>-<n>-V/                 the gated reward folder (V: slack1, slack2, nn)
#   OUT/<task>-<n>-V.audit.json       bicql audit --json
#   OUT/<task>-<n>-V.along.txt        bicql paid --along 100 on the cell's own demonstrations
#   scripts/screen-slack.sh OUT
set -euo pipefail
out=${1:?usage: scripts/screen-slack.sh OUT}
root="$(cd "$(dirname "$0")/.." && pwd)"
bicql="${BICQL:-$root/scripts/bicql}"
mkdir -p "$out"
for task in hopper walker2d halfcheetah ant; do
  for n in 1 10; do
    data="$out/$task-$n.hdf5"
    policies=()
    [ "$task" = ant ] && policies=(--policies "$root/docs/results/earlier-experts/ant-630k")
    [ -f "$data" ] || "$bicql" --threads 1 dataset --task "$task" --episodes "$n" --seed 0 "${policies[@]}" --out "$data" >/dev/null
    if [ "$task" = ant ]; then gate=(--features state-actions --width 1); else gate=(--width 3); fi
    for variant in slack1 slack2 nn; do
      v="$out/$task-$n-$variant"
      case $variant in
        slack*) occupancy=(--occupancy --occupancy-slack "${variant#slack}") ;;
        nn) occupancy=() ;;
      esac
      [ -d "$v" ] || "$bicql" --threads 1 gate --reward "$root/docs/results/$task-${n}traj-default-seed0/reward" \
        --data "$data" "${gate[@]}" "${occupancy[@]}" --out "$v" >/dev/null
      if [ ! -f "$v.audit.json" ]; then
        "$bicql" --threads 1 audit --reward "$v" --task "$task" --json >"$v.audit.json.tmp"
        mv "$v.audit.json.tmp" "$v.audit.json"
      fi
      if [ ! -f "$v.along.txt" ]; then
        "$bicql" --threads 1 paid --reward "$v" --data "$data" --along 100 >"$v.along.txt.tmp"
        mv "$v.along.txt.tmp" "$v.along.txt"
      fi
    done
    echo "$task $n done"
  done
done
