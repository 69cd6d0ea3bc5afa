#!/usr/bin/env bash
# PPO's throughput with 1, 2 and 4 actors: the same PPO run (true reward, cheetah-run, the
# quick preset's PPO: 16 envs × 500 steps a round) shortened to STEPS, through
# deploy/run_local.sh (learner + N actors over zenoh on loopback, the envs split between the
# actors), and in one process (`reed-local`, no transport) for reference. Prints a table of
# wall time and steps/s (learner's count over its whole run, updates included).
#
#   bench/ppo_scaling.sh [--steps 96000] [--actors "1 2 4"] [--task cheetah-run] [--out runs/ppo_scaling]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
steps=96000 actor_counts="1 2 4" task=cheetah-run out=runs/ppo_scaling
while [[ $# -gt 0 ]]; do
  case "$1" in
    --steps) steps=$2; shift 2 ;;
    --actors) actor_counts=$2; shift 2 ;;
    --task) task=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    *) echo "ppo_scaling.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
deploy/setup.sh
cargo build --release -q -p reed-learner -p reed-actor -p reed-teacher -p reed-local
bin="${CARGO_TARGET_DIR:-target}/release"
mkdir -p "$out"
cfg="$out/ppo.toml"
"$bin/reed-learner" preset "quick/$task/ppo" | sed "s/^num_train_steps = .*/num_train_steps = $steps/" >"$cfg"

rows=()
t0=$(date +%s.%N)
"$bin/reed-local" train --config "$cfg" --name local --runs-dir "$out" >"$out/local.out" 2>"$out/local.log"
wall=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
rows+=("| reed-local (one process) | - | $wall | $(awk -v n="$steps" -v w="$wall" 'BEGIN { printf "%.0f", n / w }') |")
for n in $actor_counts; do
  deploy/run_local.sh "$cfg" --actors "$n" --name "actors-$n" --runs-dir "$out" >"$out/actors-$n.out" 2>&1
  # The learner's own wall time (from its first step to its last), from its summary line.
  learner_s=$(grep -o "$steps steps in [0-9.]*s" "$out/actors-$n.out" | grep -o "in [0-9.]*" | cut -c4-)
  rows+=("| run_local.sh | $n | $learner_s | $(awk -v n="$steps" -v w="$learner_s" 'BEGIN { printf "%.0f", n / w }') |")
done
echo "PPO $task, $steps steps, rounds of 16 envs × 500 steps, $(nproc) cores:"
echo "| driver | actors | wall (s) | steps/s |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
