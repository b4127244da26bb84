#!/usr/bin/env bash
# Screening of the support gate on the kept paper-preset rewards (docs/results/*-default-seed0):
# regenerates each cell's demonstrations (the same seed and episodes as `bicql run`), gates the
# kept reward on states and on state-action pairs, and audits all three. Writes into OUT:
#   OUT/<cell>.hdf5, OUT/<cell>-gated-<features>/ (reward folders), OUT/<cell>-<variant>.audit.json
#   scripts/screen-gate.sh OUT
set -euo pipefail
out=${1:?usage: scripts/screen-gate.sh OUT}
root="$(cd "$(dirname "$0")/.." && pwd)"
bicql="$root/scripts/bicql"
mkdir -p "$out"
for task in hopper walker2d halfcheetah ant; do
  for n in 1 10; do
    cell="$task-${n}traj-default-seed0"
    kept="$root/docs/results/$cell/reward"
    [ -f "$out/$cell.hdf5" ] || "$bicql" dataset --task "$task" --episodes "$n" --seed 0 --out "$out/$cell.hdf5" >/dev/null
    "$bicql" audit --reward "$kept" --json >"$out/$cell-paper.audit.json"
    for features in states state-actions; do
      "$bicql" gate --reward "$kept" --data "$out/$cell.hdf5" --features "$features" --out "$out/$cell-gated-$features" >/dev/null
      "$bicql" audit --reward "$out/$cell-gated-$features" --json >"$out/$cell-gated-$features.audit.json"
    done
    echo "$cell done"
  done
done
