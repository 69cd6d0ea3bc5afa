#!/usr/bin/env bash
# Issue 33's experiment, every matrix in order, resumable (run it again after a stop and it
# goes on where it was): attribution (PEBBLE with the SAF net), length or schedule, cheetah-run
# at the long scale, walker-walk at 50 labels; then each matrix's report beside long.toml's.
#   bench/attribution.sh            (JOBS=2 by default; the runs are niced by the caller)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
jobs=${JOBS:-2}
[ -n "${REED_BIN:-}" ] || cargo build --release --locked -q -p reed-local -p reed-tools
bin=${REED_BIN:-target/release}
# Runs finished in earlier sessions, kept in the repository (bench/archive.sh save).
bench/archive.sh restore
# The walker matrices divide by long.toml's SAC runs: a seed makes one run, so copies stand in
# for running them again, and the report counts a copy once.
for m in long-saf long-qsched long-50; do
  out=$(sed -n 's/^out = "\(.*\)"$/\1/p' "bench/matrices/$m.toml")
  mkdir -p "$out"
  for sac in runs/long/long-walker-walk-sac-s*/; do
    name=$(basename "$sac")
    [ -e "$out/$name" ] || cp -r "$sac" "$out/$name"
    if [ -e "runs/long/$name.done" ] && [ ! -e "$out/$name.done" ]; then
      cp "runs/long/$name.done" "$out/$name.done"
    fi
  done
done
for m in long-saf long-qsched long-cheetah long-50; do
  "$bin/reed-exp" run "bench/matrices/$m.toml" --jobs "$jobs"
done
echo "bench/attribution.sh: every matrix finished; reports: reed-report report runs/long runs/long_saf …"
