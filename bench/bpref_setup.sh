#!/usr/bin/env bash
# B-Pref (rll-research/BPref, MIT) beside reed, for bench/bpref_vs_reed.sh: a copy of its
# source in third_party/bpref-src and a CPU venv in third_party/bpref-venv that runs its own
# train_PEBBLE.py and train_SAC.py. B-Pref is not on any registry: its source comes from
# BPREF_FROM (default ../shared/anchors/bpref, with the three CPU shims of that directory's
# README applied). torch is the wheel deploy/setup.sh installed (a .pth file points at it);
# everything else is pinned by bench/bpref-constraints.txt.
#   bench/bpref_setup.sh          (deploy/setup.sh first; needs python3.11 and PyPI)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
from=${BPREF_FROM:-../shared/anchors/bpref}
src=third_party/bpref-src venv=third_party/bpref-venv
[ -f "$from/train_PEBBLE.py" ] || { echo "bpref_setup.sh: no B-Pref source at $from (set BPREF_FROM)" >&2; exit 1; }
torch_site=$(ls -d "$PWD"/third_party/torch/lib/python3.11/site-packages 2>/dev/null) ||
  { echo "bpref_setup.sh: no third_party/torch (run deploy/setup.sh first)" >&2; exit 1; }
py=$("$PWD"/third_party/torch/bin/python -c 'import sys; print(sys._base_executable)')
if [ ! -d "$src" ]; then
  cp -r "$from" "$src.tmp" && chmod -R u+w "$src.tmp" && mv "$src.tmp" "$src"
fi
# (Built in place — a venv does not survive a move — and marked complete at the end.)
if [ ! -e "$venv/.complete" ]; then
  rm -rf "$venv"
  "$py" -m venv "$venv"
  echo "$torch_site" >"$venv/lib/python3.11/site-packages/_reed_torch.pth"
  pip="$venv/bin/pip"
  "$pip" install -q 'setuptools<66' 'wheel<0.40'
  # gym 0.21 is an sdist whose setup.py needs the old setuptools above.
  "$pip" install -q --no-build-isolation -c bench/bpref-constraints.txt gym==0.21.0
  "$pip" install -q -c bench/bpref-constraints.txt numpy dm_control==1.0.50 mujoco==3.17.0 \
    hydra-core==0.11.3 omegaconf==1.4.1 termcolor scikit-image scipy tensorboard tqdm
  "$pip" install -q --no-deps -e "$src/custom_dmc2gym"
  touch "$venv/.complete"
fi
"$venv/bin/python" -c 'import torch, dm_control, gym, hydra, dmc2gym; print("bpref_setup.sh: B-Pref venv ready, torch", torch.__version__)'
