#!/usr/bin/env bash
# The learner-speed targets, each beside PyTorch in the same invocation, REPEATS times
# (default 5), as min / median / max of the ratio, in one markdown table with the commit:
#   - one REED SPR step at cheetah's Table 6 settings (SGD, batch 12, contrastive) and at
#     quadruped's (Adam, batch 128, embed 78/12): tch (`Reed::step`) and reed's CPU step
#     (`reed_cpu`, what REED trains with on the CPU), each over PyTorch;
#   - one epoch of reward-ensemble training (3 members, 1 thread) at cheetah's sizes, beside
#     B-Pref's `train_reward`: 100 pairs in minibatches of M = 20 (the quick preset's round)
#     and 256 pairs in minibatches of 128 (B-Pref's `train_batch_size`), PEBBLE's base net,
#     and REED's SAF net at M: tch and reed's CPU step (`reward_cpu`), each over PyTorch;
#   - one full SAC update at the quick shapes (17→256×2→6, batch 256, 1 thread) and at the
#     paper's (24→1024×2→6, batch 512, 2 threads), over PyTorch f32: through libtorch (tch)
#     and reed's update (`sac_cpu`, what a CPU run trains with), each in f32 and bf16-matmul
#     (PRECISIONS="f32" leaves bf16 out: on a CPU without bfloat16 units libtorch emulates it,
#     and its paper-shape rows alone take minutes);
#   - the unsupervised phase's k-NN state entropy (a batch of 256 against 5000 stored states),
#     beside B-Pref's `compute_state_entropy`: libtorch's cdist + topk, and reed's.
# Run it on an idle machine: every process beside it moves the numbers.
#   bench/learner_speed.sh [REPEATS]
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
repeats=${1:-5}
cargo build --release --locked -q -p reed-bench
b=target/release/reed-bench
raw=$(mktemp)
for ((i = 0; i < repeats; i++)); do
  $b reed-update --iters 300 2>/dev/null | sed -n 's/^| one SPR step |/spr-cheetah|/p' >>"$raw"
  $b reed-update --iters 100 --batch 128 --optimizer adam --lr 1e-4 --obs 78 --act 12 \
    --state-embed 78 --action-embed 12 2>/dev/null | sed -n 's/^| one SPR step |/spr-quadruped|/p' >>"$raw"
  for arch in base saf; do
    $b reward-epoch --arch $arch --pairs 100 --batch 20 --epochs 10 2>/dev/null |
      sed -n "s/^| $arch, 100 pairs, minibatch 20 |/reward-M-$arch|/p" >>"$raw"
  done
  $b reward-epoch --pairs 256 --batch 128 --epochs 5 2>/dev/null |
    sed -n 's/^| base, 256 pairs, minibatch 128 |/reward-128-base|/p' >>"$raw"
  $b state-entropy --iters 50 2>/dev/null | grep '^| 256 ×' | sed 's/^|/state-entropy|/' >>"$raw"
  for p in ${PRECISIONS:-f32 bf16-matmul}; do
    $b sac-update --obs 17 --act 6 --hidden 256 --batch 256 --threads 1 --precision $p --iters 20 2>/dev/null |
      grep '^| 17' | sed "s/^|/sac-quick-$p|/" >>"$raw"
    $b sac-update --obs 24 --act 6 --hidden 1024 --batch 512 --threads 2 --precision $p --iters 10 2>/dev/null |
      grep '^| 24' | sed "s/^|/sac-paper-$p|/" >>"$raw"
  done
done
python3 - "$raw" "$(git rev-parse --short=12 HEAD)" "$repeats" <<'PY'
import statistics, sys
rows = {}
for line in open(sys.argv[1]):
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    key, vals = cells[0], cells[1:]
    ms = [float(v.split()[0]) for v in vals if v.endswith("ms")]
    rows.setdefault(key, []).append(ms)
print(f"commit {sys.argv[2]}, {sys.argv[3]} repeats; ratios over PyTorch (f32), min / median / max\n")
print("| target | PyTorch ms (median) | ours ms (median) | ratio min | median | max |")
print("|---|---:|---:|---:|---:|---:|")
def show(name, runs, col):
    torch = [r[0] for r in runs]; ours = [r[col] for r in runs]
    ratios = sorted(o / t for o, t in zip(ours, torch))
    print(f"| {name} | {statistics.median(torch):.3f} | {statistics.median(ours):.3f} | "
          f"{ratios[0]:.2f} | {statistics.median(ratios):.2f} | {ratios[-1]:.2f} |")
for task in ["cheetah", "quadruped"]:
    r = rows.get(f"spr-{task}", [])
    if r:
        show(f"SPR step, {task} (tch)", r, 1)
        show(f"SPR step, {task} (reed CPU step)", r, 2)
for key, name in [("reward-M-base", "reward epoch, base net, 100 pairs, minibatch M = 20"),
                  ("reward-M-saf", "reward epoch, SAF net, 100 pairs, minibatch M = 20"),
                  ("reward-128-base", "reward epoch, base net, 256 pairs, minibatch 128")]:
    r = rows.get(key, [])
    if r:
        show(f"{name} (tch)", r, 1)
        show(f"{name} (reed CPU step)", r, 2)
r = rows.get("state-entropy", [])
if r:
    show("state entropy, 256 × 5000 states, k = 5 (cdist + topk, tch)", r, 1)
    show("state entropy, 256 × 5000 states, k = 5 (reed's)", r, 2)
for scale in ["quick", "paper"]:
    for p in ["f32", "bf16-matmul"]:
        r = rows.get(f"sac-{scale}-{p}", [])
        if r:
            show(f"SAC update, {scale} shapes, {p} (tch)", r, 1)
            show(f"SAC update, {scale} shapes, {p} (reed's update, sac_cpu)", r, 2)
PY
rm -f "$raw"
