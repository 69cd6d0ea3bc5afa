#!/usr/bin/env bash
# Issue 16's experiment, every matrix in order, resumable (run it again after a stop and it
# goes on where it was): the faithful low-feedback matrix, its two ablations (the paper's
# heads; the old SPR cap), quadruped, then the long walker runs; then the combined report.
#   bench/faithful.sh            (JOBS=2 by default; the runs are niced)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
jobs=${JOBS:-2}
cargo build --release --locked -q -p reed-local -p reed-tools
# Runs finished in earlier sessions, kept in the repository (bench/archive.sh save).
bench/archive.sh restore
exp=target/release/reed-exp
$exp run bench/matrices/faithful.toml --jobs "$jobs"
# The ablations divide by faithful's SAC runs: a seed makes one run, so copies stand in for
# running them again, and the report counts a copy once.
for m in heads capped; do
  out=$(sed -n 's/^out = "\(.*\)"$/\1/p' "bench/matrices/$m.toml")
  mkdir -p "$out"
  for sac in runs/faithful/quick-*-sac-s*/; do
    name=$(basename "$sac")
    [ -e "$out/$name" ] || cp -r "$sac" "$out/$name"
    # A run restored from the archive has no weights, and only its marker says it finished:
    # without the marker reed-exp would run it again.
    if [ -e "runs/faithful/$name.done" ] && [ ! -e "$out/$name.done" ]; then
      cp "runs/faithful/$name.done" "$out/$name.done"
    fi
  done
  $exp run "bench/matrices/$m.toml" --jobs "$jobs"
done
$exp run bench/matrices/quadruped.toml --jobs "$jobs"
$exp run bench/matrices/long.toml --jobs "$jobs"
mkdir -p docs/results
target/release/reed-report report runs/faithful runs/heads_paper runs/capped \
  --out docs/results/faithful.svg --title "Faithful REED, quick preset" >docs/results/faithful.md
target/release/reed-report report runs/quadruped --out docs/results/quadruped.svg \
  --title "quadruped-walk, quick preset" >docs/results/quadruped.md
target/release/reed-report report runs/long --out docs/results/long.svg \
  --title "walker-walk, long preset (100k steps)" >docs/results/long.md
echo "bench/faithful.sh: reports in docs/results/{faithful,quadruped,long}.md"
