#!/usr/bin/env bash
# Sets up what is missing, builds, and runs every test of the workspace.
#   deploy/test.sh [extra cargo test args]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
deploy/setup.sh --browser --tensorboard --python-client --onnx --gym --slurm
cargo build --workspace --all-targets --locked
# Every fuzz target (wire messages, configs, label logs, checkpoints, the page's JSON) runs
# this many seconds; a failure prints the REED_FUZZ_SEED that replays it.
export REED_FUZZ_S=${REED_FUZZ_S:-10}
cargo test --workspace --locked "$@"
