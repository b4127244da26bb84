#!/usr/bin/env bash
# Copies the small artifacts of a finished scripts/peers.sh stage into docs/results/peers/<name>/<method>/: the
# learner's config and (IQ-Learn) evaluations and own policy, its reward, SAC's config, evaluations and final
# policy, and the audit (so the audit can be re-run on the kept files); not the demonstrations or checkpoints.
#
#   scripts/keep-peer.sh OUT METHOD [NAME]      (NAME defaults to OUT's folder name)
set -euo pipefail
out=${1:?usage: scripts/keep-peer.sh OUT iqlearn|csil [NAME]} method=${2:?method}
root="$(cd "$(dirname "$0")/.." && pwd)"
name=${3:-$(basename "$out")}
src="$out/$method"
[ -f "$src/audit.json" ] || { echo "keep-peer.sh: $src has no audit.json (run scripts/peers.sh to the end)" >&2; exit 1; }
dest="$root/docs/results/peers/$name/$method"
rm -rf "$dest"
mkdir -p "$dest"
cp "$src/config.json" "$src/audit.json" "$dest/"
cp "$src/sac/config.json" "$dest/sac_config.json"
cp "$src/sac/evals.csv" "$dest/sac_evals.csv"
cp -r "$src/reward" "$dest/reward"
cp -r "$src/sac/policy" "$dest/sac_policy"
if [ -d "$src/policy" ]; then cp -r "$src/policy" "$dest/policy"; fi
if [ -f "$src/evals.csv" ]; then cp "$src/evals.csv" "$dest/evals.csv"; fi
rm -f "$dest"/*/.bicql.lock
echo "kept $src in $dest"
