#!/usr/bin/env bash
# Sets up what is missing, builds, and runs every test of the workspace.
#   deploy/test.sh [extra cargo test args]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
deploy/setup.sh --browser
cargo build --workspace --all-targets --locked
cargo test --workspace --locked "$@"
