#!/usr/bin/env bash
# PrefPPO vs PrefPPO + REED at low feedback: PPO on the true reward (the normaliser), PrefPPO,
# +SimSiam and +contrastive, every seed, then the normalised-returns table and the plot.
#
#   bench/prefppo_vs_reed.sh [--scale quick] [--tasks cheetah-run] [--seeds 3] [--feedback 100]
#                            [--teacher oracle] [--jobs 2] [--out runs/prefppo_vs_reed]
#
# The same runner as bench/pebble_vs_reed.sh (resumable: finished runs are not run again).
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
exec "$here/pebble_vs_reed.sh" --tasks cheetah-run --out runs/prefppo_vs_reed --title "PrefPPO vs REED" \
  --methods "ppo prefppo prefppo-simsiam prefppo-contrastive" "$@"
