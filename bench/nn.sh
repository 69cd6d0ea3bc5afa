#!/usr/bin/env bash
# reed vs PyTorch in one run, printed as ratios: see `reed-bench nn --help`.
exec "$(dirname "${BASH_SOURCE[0]}")/torch_bench.sh" nn "$@"
