#!/usr/bin/env bash
# The low-feedback matrix (bench/matrices/low-feedback.toml: 70 quick-preset runs, about
# 4-5 h on 2 cores): builds reed-local and reed-exp, runs what is not finished (stop it any
# time; the next invocation resumes), then writes runs/low_feedback/report.{md,png,svg,csv}.
#   bench/low_feedback.sh [--jobs 2] [--matrix FILE]
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
jobs=2 matrix=bench/matrices/low-feedback.toml
while [[ $# -gt 0 ]]; do
  case "$1" in
    --jobs) jobs=$2; shift 2 ;;
    --matrix) matrix=$2; shift 2 ;;
    *) echo "low_feedback.sh: unknown argument $1" >&2; exit 2 ;;
  esac
done
deploy/setup.sh
cargo build --release --locked -q -p reed-local -p reed-tools
exec "${CARGO_TARGET_DIR:-target}/release/reed-exp" run "$matrix" --jobs "$jobs"
