#!/usr/bin/env bash
# PEBBLE vs REED at low feedback: every method × task × seed of one preset family, then the
# normalised-returns table and learning-curve plot (`reed-report report`).
#
#   bench/pebble_vs_reed.sh [--scale quick] [--tasks "cheetah-run walker-walk"] [--seeds 3]
#                           [--feedback 100] [--teacher oracle] [--jobs 2] [--out runs/pebble_vs_reed]
#                           [--methods "sac pebble ..."] [--title "PEBBLE vs REED"]
#
# Runs go to OUT/<preset-name>-s<seed>/ and each one's log to OUT/logs/. A finished run (its
# OUT/<run>.done marker) is not run again, so an interrupted bench continues where it stopped.
# Each run uses one thread; --jobs runs that many at once (one per core is right here).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

scale=quick tasks="cheetah-run walker-walk" seeds=3 feedback=100 teacher=oracle jobs=2 out=runs/pebble_vs_reed
title="PEBBLE vs REED"
methods="sac pebble pebble-saf reed-simsiam reed-contrastive"
while [[ $# -gt 0 ]]; do
  case "$1" in
    --scale) scale=$2; shift 2 ;;
    --tasks) tasks=$2; shift 2 ;;
    --seeds) seeds=$2; shift 2 ;;
    --feedback) feedback=$2; shift 2 ;;
    --teacher) teacher=$2; shift 2 ;;
    --methods) methods=$2; shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --title) title=$2; shift 2 ;;
    *) echo "pebble_vs_reed.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done

deploy/setup.sh
cargo build --release -q -p reed-local -p reed-learner
# The bench runs its own copy of the binary, so rebuilding the tree mid-bench changes nothing.
mkdir -p "$out/bin" "$out/logs"
cp "${CARGO_TARGET_DIR:-target}/release/reed-local" "$out/bin/reed-local"
bin="$out/bin/reed-local"

# Seed-major order: after the first pass every method has one seed on every task.
runs=()
for ((s = 0; s < seeds; s++)); do
  for task in $tasks; do
    for m in $methods; do
      # The true-reward baselines take no feedback amount or teacher.
      if [[ $m == sac || $m == ppo ]]; then p="$scale/$task/$m"; else p="$scale/$task/$m/$feedback/$teacher"; fi
      runs+=("$p $s")
    done
  done
done

start=$(date +%s)
run_one() {
  local preset=$1 seed=$2 name
  name="$(echo "$preset" | tr / -)-s$seed"
  [[ -e "$out/$name.done" ]] && return 0
  local t0=$(date +%s)
  if nice -n 10 "$bin" train --preset "$preset" --seed "$seed" --name "$name" --runs-dir "$out" \
      >"$out/logs/$name.log" 2>&1; then
    touch "$out/$name.done"
    echo "done  $name in $(( $(date +%s) - t0 ))s (bench at $(( $(date +%s) - start ))s)"
  else
    echo "FAILED $name: see $out/logs/$name.log" >&2
    return 1
  fi
}

echo "$title: ${#runs[@]} runs, $jobs at a time -> $out"
failed=0
for r in "${runs[@]}"; do
  while (( $(jobs -rp | wc -l) >= jobs )); do wait -n || failed=1; done
  run_one $r &
done
while (( $(jobs -rp | wc -l) > 0 )); do wait -n || failed=1; done
echo "$title: all runs in $(( $(date +%s) - start ))s"

# The report reads files only; build it from the tree as it is now.
cargo build --release -q -p reed-tools
"${CARGO_TARGET_DIR:-target}/release/reed-report" report "$out" --title "$title" --out "$out/$(basename "$out").svg" |
  tee "$out/report.md"
exit $failed
