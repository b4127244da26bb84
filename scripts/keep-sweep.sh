#!/usr/bin/env bash
# Keeps the finished jobs of a `bicql sweep` folder in docs/results/<name>/, in the sweep's own layout: its
# spec.toml and, for each job with a result.json, jobs/<id>/ with the small files (job.json, result.json,
# timings.json, report.md, return.svg, audit.json; each stage's config.json, dac.json, evals.csv and iterations.csv;
# the final policy/ and the learned reward/) — not the demonstrations, checkpoints, snapshots, per-episode logs,
# TensorBoard events or the stages' summary.json (they name this machine's paths; a job is done by its
# result.json). Unfinished jobs are skipped and named.
#
# The kept folder is itself a sweep folder, so
#   - `bicql reproduce --spec docs/results/<name>/spec.toml --out <copy> --local` on a copy of it draws the figures
#     and the table of the kept jobs, and
#   - a sweep restarted on another machine from a copy of it (`cp -r docs/results/<name> DIR`, then the same
#     `bicql sweep SPEC --out DIR`) skips the kept jobs (their job.json and result.json are there) and runs the rest:
#     what a sweep of tens of core-hours keeps of its finished jobs when the machine running it is lost.
# Run it again as more jobs finish: it replaces the kept copy of each finished job.
# tests/shipped.rs re-evaluates every kept job's policies and audit.
#
#   scripts/keep-sweep.sh SWEEP_DIR [NAME [RESULTS]]   (NAME: the sweep folder's name; RESULTS: docs/results)
set -euo pipefail
sweep=${1:?usage: scripts/keep-sweep.sh SWEEP_DIR [NAME [RESULTS]]}
[ -f "$sweep/spec.toml" ] || { echo "keep-sweep.sh: $sweep has no spec.toml (not a bicql sweep folder?)" >&2; exit 2; }
root="$(cd "$(dirname "$0")/.." && pwd)"
name=${2:-$(basename "$(cd "$sweep" && pwd)")}
dest="${3:-$root/docs/results}/$name"
mkdir -p "$dest/jobs"
cp "$sweep/spec.toml" "$dest/spec.toml.tmp" && mv "$dest/spec.toml.tmp" "$dest/spec.toml"
kept=0
unfinished=()
for job in "$sweep"/jobs/*/; do
  job=${job%/}
  id=$(basename "$job")
  if [ ! -f "$job/result.json" ]; then
    unfinished+=("$id")
    continue
  fi
  # Built beside the kept copy and swapped in, so an interrupted keep leaves the previous copy whole.
  tmp="$dest/jobs/.$id.tmp"
  rm -rf "$tmp"
  mkdir -p "$tmp"
  (
    cd "$job"
    for f in job.json result.json timings.json report.md return.svg audit.json; do
      if [ -f "$f" ]; then cp "$f" "$tmp/"; fi
    done
    # Each stage's records (stages nest: iqlearn/sac), its final policy and its learned reward.
    find . -mindepth 2 -maxdepth 3 -type f \
      \( -name config.json -o -name dac.json -o -name evals.csv -o -name iterations.csv \) \
      -not -path '*/checkpoints/*' -print0 |
      while IFS= read -r -d '' f; do
        mkdir -p "$tmp/$(dirname "$f")"
        cp "$f" "$tmp/$f"
      done
    find . -mindepth 2 -maxdepth 3 -type d \( -name policy -o -name reward \) -print0 |
      while IFS= read -r -d '' d; do
        mkdir -p "$tmp/$(dirname "$d")"
        cp -r "$d" "$tmp/$d"
      done
  )
  find "$tmp" -name .bicql.lock -delete
  rm -rf "$dest/jobs/$id"
  mv "$tmp" "$dest/jobs/$id"
  kept=$((kept + 1))
done
echo "kept $kept finished job(s) of $sweep in $dest"
if [ ${#unfinished[@]} -gt 0 ]; then echo "not finished (not kept): ${unfinished[*]}"; fi
