#!/usr/bin/env bash
# Learning unchanged by the hand-written CPU steps (issue 17): the quick SAC preset on
# cheetah-run, seeds 0..SEEDS-1 (default 5), once with `device.engine = "auto"` (sac_cpu, what a CPU run trains
# with) and once with `"libtorch"` (libtorch's ops and autograd), then the curves side by side
# and each engine's mean evaluation return (over all evaluations, and the last) with a 95 %
# bootstrap interval of auto − libtorch over seeds and an exact permutation test (at a few
# seeds a percentile bootstrap is too narrow). Resumable: a finished run is skipped.
#   bench/engine_check.sh [OUT]        (default runs/engine_check; runs one at a time, niced)
# PRESET picks another preset (default quick/cheetah-run/sac): a learned-reward one, e.g.
#   PRESET=quick/cheetah-run/pebble/100/oracle bench/engine_check.sh runs/engine_check_pebble
# checks SAC's, the reward ensemble's (reward_cpu) and, for REED presets, the SPR step at once.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out=${1:-runs/engine_check}
cargo build --release --locked -q -p reed-local -p reed-tools
mkdir -p "$out/bin"
# A frozen copy: a rebuild while this runs does not change the binary half-way.
cp target/release/reed-local target/release/reed-report "$out/bin/"
preset=${PRESET:-quick/cheetah-run/sac}
# Run names: cheetah-sac-{engine}-s{seed} for the default (as earlier checks named them), else
# the preset's path with dashes.
tag=$([ "$preset" = quick/cheetah-run/sac ] && echo cheetah-sac || echo "${preset//\//-}")
seeds=${SEEDS:-5}
for ((seed = 0; seed < seeds; seed++)); do
  for engine in auto libtorch; do
    name="$tag-$engine-s$seed"
    [ -e "$out/$name.done" ] && continue
    resume=()
    [ -e "$out/$name/checkpoint/state.bin" ] && resume=(--resume)
    echo "engine_check: $name"
    nice -n 10 "$out/bin/reed-local" train --preset $preset --seed $seed --name "$name" \
      --runs-dir "$out" --set device.engine=$engine "${resume[@]}" >"$out/$name.log" 2>&1
    touch "$out/$name.done"
  done
done
"$out/bin/reed-report" plot "$out"/"$tag"-auto-s*/ "$out"/"$tag"-libtorch-s*/ --out "$out/curves.svg"
python3 - "$out" "$seeds" "$tag" "$preset" <<'PY'
import itertools, json, random, statistics, sys, pathlib
out, n, tag, preset = pathlib.Path(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
def evals(run):
    rows = [json.loads(l) for l in open(run / "metrics.jsonl")]
    return [r["eval_return"] for r in rows if r.get("kind") == "eval"]
def stat(engine, f):
    return [f(evals(out / f"{tag}-{engine}-s{s}")) for s in range(n)]
def interval(a, b, n=10000, rng=random.Random(0)):
    d = sorted(statistics.mean(rng.choices(a, k=len(a))) - statistics.mean(rng.choices(b, k=len(b))) for _ in range(n))
    return d[int(0.025 * n)], d[int(0.975 * n) - 1]
def permutation_p(a, b):
    """Two-sided exact permutation test of the difference in means."""
    pooled, k, obs = a + b, len(a), abs(statistics.mean(a) - statistics.mean(b))
    splits = list(itertools.combinations(range(len(pooled)), k))
    hits = sum(abs(statistics.mean([pooled[i] for i in c]) - statistics.mean([pooled[i] for i in range(len(pooled)) if i not in c])) >= obs - 1e-12 for c in splits)
    return hits / len(splits)
commits = {e: json.loads(open(out / f"{tag}-{e}-s0" / "metrics.jsonl").readline())["commit"] for e in ["auto", "libtorch"]}
print(f"{preset}, seeds 0-{n - 1}, commit {commits['auto']}\n")
print("| statistic | auto (reed's steps) per seed | libtorch per seed | auto − libtorch, 95 % bootstrap | permutation p | verdict |")
print("|---|---|---|---:|---:|---|")
for label, f in [("mean eval return, all evaluations", statistics.mean), ("last eval return", lambda e: e[-1])]:
    a, b = stat("auto", f), stat("libtorch", f)
    lo, hi = interval(a, b)
    p = permutation_p(a, b)
    # A difference is shown only when both agree: the interval excludes 0 and p < 0.05.
    verdict = "no difference shown" if (lo <= 0 <= hi or p >= 0.05) else ("auto ahead" if lo > 0 else "libtorch ahead")
    fmt = lambda v: ", ".join(f"{x:.1f}" for x in v)
    print(f"| {label} | {fmt(a)} | {fmt(b)} | {statistics.mean(a) - statistics.mean(b):+.1f} [{lo:+.1f}, {hi:+.1f}] | {p:.2f} | {verdict} |")
def wall(run):
    return max(json.loads(l).get("wall_s", 0) for l in open(run / "metrics.jsonl"))
for e in ["auto", "libtorch"]:
    print(f"\nwall time per run, {e}: " + ", ".join(f"{wall(out / f'{tag}-{e}-s{s}') / 60:.1f} min" for s in range(n)))
PY
