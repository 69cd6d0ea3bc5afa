#!/usr/bin/env bash
# Control steps/s of every task, reed vs dm_control in one run, with raw mj_step as the limit.
#   bench/env_throughput.sh [--steps N] [--repeats R]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
deploy/setup.sh --python-anchors
cargo build --release -q -p reed-bench
exec target/release/reed-bench env-throughput --python "$root/third_party/venv/bin/python" "$@"
