#!/usr/bin/env bash
# Screening of BiCQL-ML learner variants (issue 13) by the reward audit: on the screening demonstrations
# (seed 0, as `bicql run --seed 0` makes them; never a reported seed of the gated grid), learns the gated
# preset's reward with each variant at the default budget and audits it (non-negative scaling, as SAC sees
# it). Resumable: a finished variant is skipped, a killed one resumed. Writes into OUT:
#   OUT/<cell>.hdf5, OUT/<cell>-<variant>/ (`bicql irl` folders), OUT/<cell>-<variant>.audit.json
#   scripts/screen-variants.sh OUT NAME='{BiCqlConfig fields}' [NAME='{...}' ...] [-- TASK...]
# (default tasks: walker2d halfcheetah hopper ant; TRAJECTORIES=10; BICQL=the binary). The gate of the
# gated preset is added to every variant; '{}' is the gated preset itself.
set -euo pipefail
out=${1:?usage: scripts/screen-variants.sh OUT NAME='{...}' [...] [-- TASK...]}
shift
variants=()
while [ $# -gt 0 ] && [ "$1" != -- ]; do
  case "$1" in
    *=*) variants+=("$1") ;;
    *) echo "screen-variants.sh: '$1' is not NAME='{json}' (tasks go after --)" >&2; exit 2 ;;
  esac
  shift
done
[ $# -gt 0 ] && shift
tasks=("$@")
[ ${#tasks[@]} -gt 0 ] || tasks=(walker2d halfcheetah hopper ant)
[ ${#variants[@]} -gt 0 ] || { echo "screen-variants.sh: no variant given" >&2; exit 2; }
root="$(cd "$(dirname "$0")/.." && pwd)"
bicql=${BICQL:-"$root/scripts/bicql"}
n=${TRAJECTORIES:-10}
mkdir -p "$out"
for task in "${tasks[@]}"; do
  cell="$task-${n}traj-seed0"
  [ -f "$out/$cell.hdf5" ] || "$bicql" dataset --task "$task" --episodes "$n" --seed 0 --out "$out/$cell.hdf5" >/dev/null
  # The gated preset's gate (Preset::gate_for): Ant on state-action pairs at width 1, the others on states at width 3.
  if [ "$task" = ant ]; then
    gate='"support_gate": {"features": "state_actions", "width": 1.0, "occupancy": true}'
  else
    gate='"support_gate": {"features": "states", "width": 3.0, "occupancy": true}'
  fi
  for v in "${variants[@]}"; do
    name=${v%%=*}
    fields=${v#*=}
    run="$out/$cell-$name"
    [ -f "$run.audit.json" ] && continue
    if [ "$fields" = "{}" ]; then config="{$gate}"; else config="${fields%\}}, $gate}"; fi
    echo "$config" >"$run.config.json"
    if [ -d "$run/checkpoints" ]; then
      "$bicql" irl --data "$out/$cell.hdf5" --out "$run" --resume --quiet >>"$run.log" 2>&1
    else
      "$bicql" irl --data "$out/$cell.hdf5" --config "$run.config.json" --out "$run" --quiet >>"$run.log" 2>&1
    fi
    "$bicql" audit --reward "$run/reward" --json >"$run.audit.json.tmp"
    mv "$run.audit.json.tmp" "$run.audit.json"
    echo "$cell $name: $(grep -o '"min_margin": *[^,]*' "$run.audit.json") $(grep -o '"worst_set": *"[^"]*"' "$run.audit.json")"
  done
done
