#!/usr/bin/env bash
# Sets up what is missing, builds, and runs the default job on this machine.
#
# Today's default job: one random-policy episode of every task (walker-walk, cheetah-run,
# quadruped-walk), printing each episode's return and the steps/s. The learner, teacher and
# actor processes replace it as they land (see ARCHITECTURE.md).
#   deploy/run_local.sh [--episodes N]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
episodes=1
while [ $# -gt 0 ]; do
  case "$1" in
    --episodes) episodes=$2; shift 2 ;;
    -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
    *) echo "run_local.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
deploy/setup.sh
cargo build --release --locked -q -p reed-actor
for task in walker-walk cheetah-run quadruped-walk; do
  target/release/reed-actor random --task "$task" --seed 0 --episodes "$episodes"
done
