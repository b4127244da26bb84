#!/usr/bin/env bash
# Copies the small artifacts of a finished peer stage into docs/results/peers/<name>/<method>/: the learner's
# config and (IQ-Learn) evaluations and own policy, its reward, SAC's config, evaluations and final policy, and
# the audit, with the cell's BC policy beside them (<name>/bc_policy) when it was in the audit's bank, so
# tests/shipped.rs re-runs the audit on the kept files; not the demonstrations or checkpoints. OUT is a
# scripts/peers.sh folder or a `bicql run --iqlearn --csil` folder (the same layout); scripts/keep-result.sh
# keeps a run's peer stages through this script, into docs/results/<name>/<method>/.
#
# METHOD dac keeps a finished `bicql dac --out OUT/dac` run (the online peer, no reward to audit): its
# configs, evaluations and final policy, which tests/shipped.rs re-evaluates.
#
#   scripts/keep-peer.sh OUT METHOD [NAME [DEST]]   (NAME: OUT's folder name; DEST: docs/results/peers)
set -euo pipefail
out=${1:?usage: scripts/keep-peer.sh OUT iqlearn|csil|dac [NAME [DEST]]} method=${2:?method}
root="$(cd "$(dirname "$0")/.." && pwd)"
name=${3:-$(basename "$out")}
if [ "$method" = dac ]; then
  src="$out/dac"
  [ -d "$src/policy" ] || { echo "keep-peer.sh: $src has no final policy (run bicql dac to the end)" >&2; exit 1; }
  dest="${4:-$root/docs/results/peers}/$name/dac"
  rm -rf "$dest"
  mkdir -p "$dest"
  cp "$src/config.json" "$src/dac.json" "$src/evals.csv" "$dest/"
  cp -r "$src/policy" "$dest/policy"
  rm -f "$dest/policy/.bicql.lock"
  echo "kept $src in $dest"
  exit 0
fi
src="$out/$method"
[ -f "$src/audit.json" ] || { echo "keep-peer.sh: $src has no audit.json (run scripts/peers.sh to the end)" >&2; exit 1; }
cell="${4:-$root/docs/results/peers}/$name"
dest="$cell/$method"
rm -rf "$dest"
mkdir -p "$dest"
cp "$src/config.json" "$src/audit.json" "$dest/"
cp "$src/sac/config.json" "$dest/sac_config.json"
cp "$src/sac/evals.csv" "$dest/sac_evals.csv"
cp -r "$src/reward" "$dest/reward"
cp -r "$src/sac/policy" "$dest/sac_policy"
if [ -d "$src/policy" ]; then cp -r "$src/policy" "$dest/policy"; fi
if [ -f "$src/evals.csv" ]; then cp "$src/evals.csv" "$dest/evals.csv"; fi
# (keep-result.sh has kept the run's BC policy already when it calls this: copied once, not twice)
if [ -d "$out/bc/policy" ] && ! diff -rq --exclude=.bicql.lock "$out/bc/policy" "$cell/bc_policy" >/dev/null 2>&1; then
  rm -rf "$cell/bc_policy"
  cp -r "$out/bc/policy" "$cell/bc_policy"
fi
rm -f "$dest"/*/.bicql.lock "$cell"/bc_policy/.bicql.lock
echo "kept $src in $dest"
