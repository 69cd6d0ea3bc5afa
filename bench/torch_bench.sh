#!/usr/bin/env bash
# Shared by bench/{nn,sac_update,reed_update}.sh: set up, build, and run one reed-bench
# subcommand against PyTorch 2.13 from third_party/torch, in one run.
#   bench/torch_bench.sh SUBCOMMAND [ARGS...]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
sub=$1
shift
deploy/setup.sh
cargo build --release -q -p reed-bench
exec target/release/reed-bench "$sub" --python "$root/third_party/torch/bin/python" "$@"
