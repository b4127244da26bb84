#!/usr/bin/env bash
# Compares the jobs of a `bicql sweep` over assets/sweeps/default.toml with the cells kept in docs/results
# (`<task>-<N>traj-default-gated-seed<S>/`, made by `bicql --threads 1 run` — the job's command — in earlier
# sessions, often on another machine): the BiCQL-ML iterations' diagnostics, the learned reward and its
# support, SAC's evaluations (every column but the wall time) and final policy (its card without the wall time
# it records), BC's evaluations and policy.
# A job still running is compared as far as it went (its evaluations so far against the kept ones' first
# lines). Prints one line per file compared, and the `gemm` kernels the job ran with (its timings.json): the
# kept cells were made on AVX-512 CPUs (`avx512f`), and a CPU with other vector units gives other numbers
# from BiCQL-ML's first iteration on (docs/results.md). Exits 1 when any file differs.
#
#   scripts/check-reproduction.sh SWEEP_DIR [KEPT_ROOT]     (KEPT_ROOT defaults to docs/results)
set -euo pipefail
if [ $# -lt 1 ]; then echo "usage: scripts/check-reproduction.sh SWEEP_DIR [KEPT_ROOT]" >&2; exit 2; fi
sweep=$1
root="$(cd "$(dirname "$0")/.." && pwd)"
kept_root=${2:-$root/docs/results}
[ -d "$sweep/jobs" ] || { echo "check-reproduction.sh: $sweep has no jobs/ folder (not a bicql sweep folder?)" >&2; exit 2; }

differ=0
# Prints the CSV without its `wall_s` column (a measurement of the machine, not a result).
without_wall() {
  awk -F, 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "wall_s") w = i }
           { out = ""; for (i = 1; i <= NF; i++) if (i != w) out = out (out == "" ? "" : ",") $i; print out }' "$1"
}
# Prints a JSON file without its `"wall_s": …` lines (a policy card records its training's wall time).
without_wall_json() { grep -v '^ *"wall_s": ' "$1" || true; }
# compare NAME NEW KEPT [prefix]: identical files, or (prefix) NEW's lines are the first lines of KEPT.
compare() {
  local name=$1 new=$2 kept=$3 prefix=${4:-}
  if [ ! -e "$new" ]; then echo "  $name: not made yet"; return; fi
  if [ ! -e "$kept" ]; then echo "  $name: nothing kept to compare with"; return; fi
  local a b
  case $new in
    *.csv) a=$(without_wall "$new"); b=$(without_wall "$kept") ;;
    *.json) a=$(without_wall_json "$new"); b=$(without_wall_json "$kept") ;;
    *) a=$(sha256sum <"$new"); b=$(sha256sum <"$kept") ;;
  esac
  if [ "$a" = "$b" ]; then
    echo "  $name: identical"
  elif [ -n "$prefix" ] && [[ $b == "$a"$'\n'* ]]; then
    echo "  $name: identical as far as it went ($(($(printf '%s\n' "$a" | wc -l) - 1)) of $(($(printf '%s\n' "$b" | wc -l) - 1)) rows)"
  else
    local d
    d=$(diff <(printf "%s\n" "$a") <(printf "%s\n" "$b") | head -4 | tr "\n" " " || true)
    echo "  $name: DIFFERS (here, then kept: $d)"
    differ=1
  fi
}

for job in "$sweep"/jobs/*-gated-seed*; do
  [ -d "$job" ] || continue
  id=$(basename "$job")
  task=${id%%-*}
  rest=${id#*-}
  traj=${rest%%traj-*}
  seed=${id##*-seed}
  kept="$kept_root/$task-${traj}traj-default-gated-seed$seed"
  if [ ! -d "$kept" ]; then echo "$id: no kept cell $kept"; continue; fi
  kernels=
  if [ -f "$job/timings.json" ]; then
    kernels=$(tr -d ' \n' <"$job/timings.json" | sed -n 's/.*"kernels":\[\([^]]*\)\].*/\1/p' | tr -d '"')
  fi
  echo "$id (${kernels:-unrecorded} kernels) against $kept:"
  compare "irl/iterations.csv" "$job/irl/iterations.csv" "$kept/irl_iterations.csv" prefix
  for f in reward.json reward.safetensors support.safetensors; do
    compare "irl/reward/$f" "$job/irl/reward/$f" "$kept/reward/$f"
  done
  compare "sac/evals.csv" "$job/sac/evals.csv" "$kept/sac_evals.csv" prefix
  for f in policy.json policy.safetensors; do
    compare "sac/policy/$f" "$job/sac/policy/$f" "$kept/policy/$f"
    compare "bc/policy/$f" "$job/bc/policy/$f" "$kept/bc_policy/$f"
  done
  compare "bc/evals.csv" "$job/bc/evals.csv" "$kept/bc_evals.csv" prefix
done
exit $differ
