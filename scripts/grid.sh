#!/usr/bin/env bash
# The paper's grid: `bicql run` on every task with a shipped expert × {1, 10} expert trajectories × seeds,
# then one table of all of them (docs/results.md) and the paper-style figures (bicql figures, in <out>/figures).
# Every run resumes where it stopped, so the script can be killed and started again. Runs go two at a time
# with one thread each (two 1-thread runs side by side use the two cores better than one 2-thread run;
# docs/benchmarks.md).
#
# Each run also trains the baselines on its demonstrations: BC, ValueDICE unless --no-valuedice, and DAC (online,
# the same env steps as SAC on the learned reward) unless --no-dac.
#
#   scripts/grid.sh [--budget default] [--preset gated|paper] [--seeds "0 1 2"]
#                   [--tasks "hopper walker2d halfcheetah ant"] [--out runs/grid] [--no-valuedice] [--no-dac]
# Run folders are <out>/<task>-<N>traj-<budget>-<preset>-seed<seed>.
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
budget=default preset=gated seeds="0" tasks="hopper walker2d halfcheetah ant" out=runs/grid trajectories="1 10" parallel=2
valuedice=--valuedice dac=--dac
while [ $# -gt 0 ]; do
  case "$1" in
    --budget) budget="$2"; shift 2 ;;
    --preset) preset="$2"; shift 2 ;;
    --seeds) seeds="$2"; shift 2 ;;
    --tasks) tasks="$2"; shift 2 ;;
    --trajectories) trajectories="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --parallel) parallel="$2"; shift 2 ;;
    --no-valuedice) valuedice=""; shift ;;
    --no-dac) dac=""; shift ;;
    *) echo "grid.sh: unknown argument $1 (see the header of $0)" >&2; exit 2 ;;
  esac
done
"$root/scripts/setup-system.sh"
cargo build --quiet --release --locked --manifest-path "$root/Cargo.toml" -p bicql-cli
bicql="${CARGO_TARGET_DIR:-$root/target}/release/bicql"
mkdir -p "$out"
jobs=()
for task in $tasks; do
  if [ ! -f "$root/assets/policies/$task/returns.json" ]; then
    echo "grid.sh: no shipped expert for $task yet (assets/policies/$task); skipped" >&2
    continue
  fi
  for n in $trajectories; do
    for seed in $seeds; do
      jobs+=("$task $n $seed")
    done
  done
done
if [ "${#jobs[@]}" -eq 0 ]; then
  echo "grid.sh: nothing to run (no task of \"$tasks\" has a shipped expert)" >&2
  exit 1
fi
run_one() {
  local task=$1 n=$2 seed=$3
  local dir="$out/$task-${n}traj-$budget-$preset-seed$seed"
  "$bicql" --threads 1 run --quiet --task "$task" --trajectories "$n" --budget "$budget" --preset "$preset" --seed "$seed" \
    $valuedice $dac --out "$dir" > "$dir.log" 2>&1 && echo "done: $dir" || echo "FAILED: $dir (see $dir.log)" >&2
}
running=0
for job in "${jobs[@]}"; do
  run_one $job &
  running=$((running + 1))
  if [ "$running" -ge "$parallel" ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait
"$bicql" results "$out"/*/ | tee "$out/results.md"
"$bicql" figures "$out" --out "$out/figures"
