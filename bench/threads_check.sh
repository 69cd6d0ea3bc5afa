#!/usr/bin/env bash
# Issue 38's check that one run on two cores learns as one on one core does: long-threads.toml
# (REED-contrastive at device.threads = 2, walker-walk, 100 oracle labels, seeds 0-2) beside
# long.toml's one-thread runs (bench/archive.sh keeps them), resumably (run it again after a
# stop and it goes on); then the report of both, whose ablation row is the two-thread runs
# against the one-thread ones. The runs are deterministic whatever shares the machine.
#   bench/threads_check.sh            (REED_BIN=a directory of release binaries, else built here)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
[ -n "${REED_BIN:-}" ] || cargo build --release --locked -q -p reed-local -p reed-tools
bin=${REED_BIN:-target/release}
bench/archive.sh restore
# The divisor is long.toml's SAC runs of the same seeds: one config and seed make one run.
mkdir -p runs/long_threads
for s in 0 1 2; do
  name=long-walker-walk-sac-s$s
  [ -e "runs/long_threads/$name" ] || cp -r "runs/long/$name" "runs/long_threads/$name"
  [ -e "runs/long_threads/$name.done" ] || cp "runs/long/$name.done" "runs/long_threads/$name.done"
done
"$bin/reed-exp" run bench/matrices/long-threads.toml --jobs 1
"$bin/reed-report" report runs/long runs/long_threads --title "REED-contrastive on one core and on two" \
  --out runs/long_threads/one_vs_two_threads.svg > runs/long_threads/one_vs_two_threads.md
echo "bench/threads_check.sh: report in runs/long_threads/one_vs_two_threads.md"
