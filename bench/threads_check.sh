#!/usr/bin/env bash
# Issue 38's check that one run on two cores learns as one on one core does: a matrix of
# REED-contrastive at device.threads = 2 (walker-walk, 100 oracle labels, seeds 0-4; by default
# long-threads-paired.toml, the two-thread mode from 642e959) beside long.toml's one-thread runs
# (bench/archive.sh keeps them), resumably (run it again after a stop and it goes on); then the
# report of both, whose ablation row is the two-thread runs against the one-thread ones. The
# runs are deterministic whatever shares the machine.
#   bench/threads_check.sh [MATRIX]   (REED_BIN=a directory of release binaries, else built here)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
matrix=${1:-bench/matrices/long-threads-paired.toml}
out=$(sed -n 's/^out = "\(.*\)"$/\1/p' "$matrix")
[ -n "$out" ] || { echo "bench/threads_check.sh: no out = \"...\" line in $matrix" >&2; exit 2; }
[ -n "${REED_BIN:-}" ] || cargo build --release --locked -q -p reed-local -p reed-tools
bin=${REED_BIN:-target/release}
bench/archive.sh restore
# The divisor is long.toml's SAC runs of the same seeds: one config and seed make one run.
mkdir -p "$out"
for s in 0 1 2 3 4; do
  name=long-walker-walk-sac-s$s
  [ -e "$out/$name" ] || cp -r "runs/long/$name" "$out/$name"
  [ -e "$out/$name.done" ] || cp "runs/long/$name.done" "$out/$name.done"
done
"$bin/reed-exp" run "$matrix" --jobs 1
"$bin/reed-report" report runs/long "$out" --title "REED-contrastive on one core and on two" \
  --out "$out/one_vs_two_threads.svg" > "$out/one_vs_two_threads.md"
echo "bench/threads_check.sh: report in $out/one_vs_two_threads.md"
