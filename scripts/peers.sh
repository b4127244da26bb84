#!/usr/bin/env bash
# One peer reward learner of issue 11 on one cell, as `bicql run --iqlearn` / `--csil` runs it (the same
# demonstrations, learner config, SAC config, scaling and audit bank), but standalone: a cell whose BiCQL-ML and
# SAC stages are already kept needs only this stage, not the whole run again. Resumable: run it again after a kill.
#
#   scripts/peers.sh iqlearn|csil TASK TRAJECTORIES SEED OUT [BC_POLICY]
#
# Writes OUT/demonstrations.hdf5 (`bicql dataset --episodes N --seed S`, the run's own), OUT/<method>/ (the
# learner: reward/, and IQ-Learn's own policy/ and evals.csv), OUT/<method>/sac/ (SAC on that reward, the task's
# default budget, non-negative scaling) and OUT/<method>/audit.json (the reward as SAC saw it, with SAC's policy,
# IQ-Learn's own and BC_POLICY, e.g. the kept cell's bc_policy, copied to OUT/bc/policy as in a run's folder, in
# the bank). BICQL: the binary (default scripts/bicql).
set -euo pipefail
method=${1:?usage: scripts/peers.sh iqlearn|csil TASK TRAJECTORIES SEED OUT [BC_POLICY]}
task=${2:?task} n=${3:?trajectories} seed=${4:?seed} out=${5:?out} bc=${6:-}
case "$method" in iqlearn|csil) ;; *) echo "peers.sh: method is iqlearn or csil, not '$method'" >&2; exit 2 ;; esac
root="$(cd "$(dirname "$0")/.." && pwd)"
bicql=${BICQL:-"$root/scripts/bicql"}
case "$task" in hopper|walker2d|halfcheetah|ant) ;; *) echo "peers.sh: unknown task '$task'" >&2; exit 2 ;; esac
mkdir -p "$out"
data="$out/demonstrations.hdf5"
[ -f "$data" ] || "$bicql" --threads 1 dataset --task "$task" --episodes "$n" --seed "$seed" --out "$data"
dir="$out/$method"
resume=(); [ -d "$dir/checkpoints" ] && resume=(--resume)
[ -f "$dir/summary.json" ] || "$bicql" --threads 1 "$method" --quiet --data "$data" --seed "$seed" --out "$dir" "${resume[@]}"
resume=(); [ -d "$dir/sac/checkpoints" ] && resume=(--resume)
# `--budget default`: SAC's settings in `bicql run --budget default` (the task's env steps, evaluations every 10k).
"$bicql" --threads 1 sac --quiet --task "$task" --budget default \
  --seed "$seed" --reward "$dir/reward" --reward-scaling non-negative --out "$dir/sac" "${resume[@]}"
# The bank in `bicql run`'s order: BC, SAC on this reward, IQ-Learn's own policy.
bank=()
if [ -n "$bc" ]; then
  [ "$bc" -ef "$out/bc/policy" ] || { rm -rf "$out/bc/policy"; mkdir -p "$out/bc"; cp -r "$bc" "$out/bc/policy"; }
  bank+=(--policy "bc=$out/bc/policy")
fi
bank+=(--policy "sac-on-this-reward=$dir/sac/policy")
[ "$method" = iqlearn ] && bank+=(--policy "iqlearn-policy=$dir/policy")
"$bicql" --threads 1 audit --reward "$dir/reward" --task "$task" "${bank[@]}" --json >"$dir/audit.json.tmp"
mv "$dir/audit.json.tmp" "$dir/audit.json"
echo "$method on $task, $n trajectories, seed $seed: SAC's last evaluation $(tail -n 1 "$dir/sac/evals.csv" | cut -d, -f2)"
