#!/usr/bin/env bash
# Screening of the support gate on the kept paper-preset rewards (docs/results/*-default-seed0),
# by the reward audit only (no agent is trained): regenerates each cell's demonstrations (the same
# seed and episodes as `bicql run`), gates the kept reward in each variant below, and audits the
# paper reward and every variant. Writes into OUT:
#   OUT/<cell>.hdf5, OUT/<cell>-<variant>/ (gated reward folders), OUT/<cell>-<variant>.audit.json
#   scripts/screen-gate.sh OUT
set -euo pipefail
out=${1:?usage: scripts/screen-gate.sh OUT}
root="$(cd "$(dirname "$0")/.." && pwd)"
bicql="$root/scripts/bicql"
# name: the arguments of `bicql gate`
variants=(
  "nn-states-w1:--features states --width 1"
  "nn-state-actions-w1:--features state-actions --width 1"
  "occ-states-w1:--features states --width 1 --occupancy"
  "occ-states-w3:--features states --width 3 --occupancy"
)
mkdir -p "$out"
for task in hopper walker2d halfcheetah ant; do
  for n in 1 10; do
    cell="$task-${n}traj-default-seed0"
    kept="$root/docs/results/$cell/reward"
    [ -f "$out/$cell.hdf5" ] || "$bicql" dataset --task "$task" --episodes "$n" --seed 0 --out "$out/$cell.hdf5" >/dev/null
    [ -f "$out/$cell-paper.audit.json" ] || "$bicql" audit --reward "$kept" --json >"$out/$cell-paper.audit.json"
    for v in "${variants[@]}"; do
      name=${v%%:*}
      [ -f "$out/$cell-$name.audit.json" ] && continue
      rm -rf "$out/$cell-$name"   # a gated reward is written whole into a new folder
      # shellcheck disable=SC2086
      "$bicql" gate --reward "$kept" --data "$out/$cell.hdf5" ${v#*:} --out "$out/$cell-$name" >/dev/null
      "$bicql" audit --reward "$out/$cell-$name" --json >"$out/$cell-$name.audit.json.tmp"
      mv "$out/$cell-$name.audit.json.tmp" "$out/$cell-$name.audit.json"
    done
    echo "$cell done"
  done
done
