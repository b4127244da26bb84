#!/usr/bin/env bash
# Copies the small artifacts of a finished `bicql run` folder into docs/results/<name>/ (what the repo keeps of
# a result: report, plot, result.json, the reward audit, both configs, the per-iteration and evaluation logs, the learned reward and
# the final SAC policy, DAC's when it ran, the peers' stages (IQ-Learn, CSIL: through scripts/keep-peer.sh) and the
# true-reward control's evaluations; not the demonstrations, checkpoints or policy snapshots). `bicql figures
# docs/results` reads the kept folders.
#
#   scripts/keep-result.sh RUN [NAME]     (NAME defaults to the run folder's name)
set -euo pipefail
run=${1:?usage: scripts/keep-result.sh RUN [NAME]}
root="$(cd "$(dirname "$0")/.." && pwd)"
name=${2:-$(basename "$run")}
[ -f "$run/result.json" ] || { echo "keep-result.sh: $run has no result.json (an unfinished run?)" >&2; exit 1; }
dest="$root/docs/results/$name"
mkdir -p "$dest"
cp "$run/report.md" "$run/result.json" "$run/return.svg" "$dest/"
if [ -f "$run/audit.json" ]; then cp "$run/audit.json" "$dest/"; fi
cp "$run/irl/config.json" "$dest/irl_config.json"
cp "$run/irl/iterations.csv" "$dest/irl_iterations.csv"
cp "$run/sac/config.json" "$dest/sac_config.json"
cp "$run/sac/evals.csv" "$dest/sac_evals.csv"
for baseline in bc valuedice dac; do
  if [ -f "$run/$baseline/evals.csv" ]; then cp "$run/$baseline/evals.csv" "$dest/${baseline}_evals.csv"; fi
done
rm -rf "$dest/reward" "$dest/policy" "$dest/dac_policy" "$dest/bc_policy"
# A bank.json names the earlier expert of a run made before it was re-chosen; a run kept now is of the current one.
rm -f "$dest/bank.json"
cp -r "$run/irl/reward" "$dest/reward"
cp -r "$run/sac/policy" "$dest/policy"
# BC's policy too when the run audited its reward: it is in the audit's bank, so the audit can be re-run.
if [ -f "$run/audit.json" ] && [ -d "$run/bc/policy" ]; then cp -r "$run/bc/policy" "$dest/bc_policy"; fi
if [ -d "$run/dac/policy" ]; then
  cp "$run/dac/config.json" "$dest/dac_sac_config.json"
  cp "$run/dac/dac.json" "$dest/dac_config.json"
  cp -r "$run/dac/policy" "$dest/dac_policy"
fi
rm -rf "$dest/iqlearn" "$dest/csil"
for peer in iqlearn csil; do
  if [ -f "$run/$peer/audit.json" ]; then "$root/scripts/keep-peer.sh" "$run" "$peer" "$name" "$root/docs/results" >/dev/null; fi
done
rm -f "$dest/true_reward_sac_config.json" "$dest/true_reward_evals.csv"
if [ -f "$run/true-reward/evals.csv" ]; then
  cp "$run/true-reward/config.json" "$dest/true_reward_sac_config.json"
  cp "$run/true-reward/evals.csv" "$dest/true_reward_evals.csv"
fi
rm -f "$dest"/*/.bicql.lock
echo "kept $run in $dest"
