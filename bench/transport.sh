#!/usr/bin/env bash
# Transport on this machine, over loopback zenoh:
#   1. transition batches actor→learner (batches/s, transitions/s, MB/s, losses) and policy
#      broadcast latency (reed-bench transport);
#   2. scaling: env steps/s that 1, 2 and 4 actor processes (cheetah-run, acting with a 2×256
#      policy) produce when nothing paces them (reed-bench actor-sink stands in for the learner);
#   3. with --run: the learner's share of time in transport (decode, encode, publish) over a
#      real distributed run at the quick preset (deploy/run_local.sh), from its summary line.
#   bench/transport.sh [--batches N] [--seconds S] [--actors "1 2 4"] [--run]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
batches=20000 seconds=20 counts="1 2 4" run=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --batches) batches=$2; shift 2 ;;
    --seconds) seconds=$2; shift 2 ;;
    --actors) counts=$2; shift 2 ;;
    --run) run=1; shift ;;
    *) echo "transport.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
deploy/setup.sh
cargo build --release --locked -q -p reed-bench -p reed-actor -p reed-learner -p reed-teacher
bin="${CARGO_TARGET_DIR:-target}/release"
port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

"$bin/reed-bench" transport --port "$(port)" --batches "$batches"

for n in $counts; do
  ep="tcp/127.0.0.1:$(port)"
  "$bin/reed-bench" actor-sink --run scaling --listen "$ep" --seconds "$seconds" &
  sink=$!
  sleep 1
  for ((i = 0; i < n; i++)); do
    "$bin/reed-actor" run --run scaling --task cheetah-run --id "a$i" --seed $((100 * i)) --connect "$ep" 2>/dev/null &
  done
  wait "$sink"
  wait
done

if [[ $run == 1 ]]; then
  deploy/run_local.sh --preset quick --name transport-share | tail -n 3
fi
