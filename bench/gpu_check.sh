#!/usr/bin/env bash
# The CUDA path's check, for a machine with an NVIDIA GPU: one script, under 10 minutes, its
# figures in one file (gpu_check.md, or $OUT/gpu_check.md where $OUT is set).
#
#   bench/gpu_check.sh
#
# It needs what deploy/setup.sh installs (the torch==2.13.0 wheel, whose libtorch carries
# CUDA, which tch =0.26.0 links) and a Rust toolchain. What it does:
#   1. the GPU, the driver, and whether libtorch sees CUDA;
#   2. the SAC, REED and reward-network benches (reed-bench; they measure the CPU, the
#      figures to set the GPU's beside);
#   3. 4000 steps of a paper preset (cheetah-run, PEBBLE + REED contrastive, SAC 2×1024
#      batch 512) with device.kind = "auto", a feedback round at 2000 and 3000, its phase
#      profile and the device its metrics say it ran on.
# Until it has run on a GPU, the CUDA path is untested: say so.
set -uo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
out=${OUT:-.}/gpu_check.md
: >"$out"
log() { echo "$@" | tee -a "$out"; }
section() { log; log "## $1"; log; }
log "# GPU check, $(date -u +%FT%TZ), commit $(git rev-parse --short=12 HEAD 2>/dev/null || echo '?')"
section "GPU"
{ nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 || echo "no nvidia-smi"; } | tee -a "$out"
timeout 240 deploy/setup.sh >/dev/null 2>&1 || log "deploy/setup.sh failed (a machine without PyPI?): third_party/ must be there already"
timeout 300 cargo build --release --locked -q -p reed-local -p reed-bench 2>&1 | tail -n 5 | tee -a "$out"
py=third_party/torch/bin/python
[ -x "$py" ] || py=python3
timeout 60 "$py" -c 'import torch; print("torch", torch.__version__, "cuda", torch.cuda.is_available(), torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")' 2>&1 | tee -a "$out"
section "Benches (CPU, one thread), beside PyTorch"
timeout 60 target/release/reed-bench reed-update --iters 200 2>&1 | grep '^|' | tee -a "$out"
timeout 60 target/release/reed-bench sac-update 2>&1 | grep '^|' | tee -a "$out"
section "4000 steps of paper/cheetah-run/reed-contrastive/100/oracle on device.kind = auto"
runs=$(mktemp -d)
timeout 420 target/release/reed-local train --preset paper/cheetah-run/reed-contrastive/100/oracle \
  --set device.kind=auto --set num_train_steps=4000 --set eval_frequency=2000 --set num_eval_episodes=2 \
  --set pebble.num_unsup_steps=1000 --set pebble.num_interact=1000 --runs-dir "$runs" 2>&1 | grep '^|\|steps in' | tee -a "$out"
metrics=$(ls "$runs"/*/metrics.jsonl 2>/dev/null | head -1)
if [ -n "$metrics" ]; then
  log
  log "device: $(grep -o '"device":"[^"]*"' "$metrics" | head -1)"
  log "rounds: $(grep -c '"kind":"feedback_round"' "$metrics"), SPR ms per round: $(grep -o '"reed_ms":[0-9.]*' "$metrics" | cut -d: -f2 | tr '\n' ' ')"
else
  log "the run wrote no metrics"
fi
rm -rf "$runs"
log
log "(written to $out)"
