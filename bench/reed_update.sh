#!/usr/bin/env bash
# REED's SPR update, reed (tch) vs PyTorch in one run: see `reed-bench reed-update --help`.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
deploy/setup.sh
cargo build --release -q -p reed-bench
exec target/release/reed-bench reed-update --python "$root/third_party/torch/bin/python" "$@"
