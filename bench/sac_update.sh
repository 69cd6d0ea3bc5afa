#!/usr/bin/env bash
# reed vs PyTorch in one run, printed as ratios: see `reed-bench sac-update --help`.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
deploy/setup.sh
cargo build --release -q -p reed-bench
exec target/release/reed-bench sac-update --python "$root/third_party/torch/bin/python" "$@"
