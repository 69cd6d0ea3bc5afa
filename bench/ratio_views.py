#!/usr/bin/env python3
"""Three readings of a report's CSV (reed-report report ... writes it beside the plot):
eq. 3 over every evaluation (what the report prints, recomputed here as a check), eq. 3 from
a given step on (leaving out the evaluations before feedback began), and the final
evaluation's ratio, each matched by seed against the true-reward baseline. Then each method
against a reference method (PEBBLE) seed by seed: the ratio of their summed evaluation
returns, which no baseline enters (a poor baseline seed inflates every eq. 3 ratio of that
seed alike), and on how many seeds the method is ahead.

    bench/ratio_views.py docs/results/low_feedback.csv [--from 7500] [--baseline sac] [--against pebble]
"""
import argparse
import csv
import statistics
from collections import defaultdict

ap = argparse.ArgumentParser()
ap.add_argument("csv")
ap.add_argument("--from", dest="start", type=int, default=7500)
ap.add_argument("--baseline", default="sac")
ap.add_argument("--against", default="pebble")
args = ap.parse_args()

curves, meta = defaultdict(dict), {}
for r in csv.DictReader(open(args.csv)):
    curves[r["run"]][int(r["step"])] = float(r["eval_return"])
    meta[r["run"]] = (r["task"], r["method"], int(r["feedback"] or 0), r["teacher"], int(r["seed"]))
base = {(t, s): curves[run] for run, (t, m, _, _, s) in meta.items() if m == args.baseline}


def ratio(c, b, lo):
    steps = [k for k in c if k >= lo]
    return sum(c[k] for k in steps) / sum(b[k] for k in steps)


cells = defaultdict(lambda: ([], [], []))
for run, (t, m, f, teacher, s) in meta.items():
    if m == args.baseline or (t, s) not in base:
        continue
    c, b = curves[run], base[(t, s)]
    last = max(c)
    for view, v in zip(cells[(t, f, teacher, m)], (ratio(c, b, 0), ratio(c, b, args.start), c[last] / b[last])):
        view.append(v)


def fmt(v):
    sd = statistics.stdev(v) if len(v) > 1 else 0.0
    return f"{statistics.mean(v):.2f} ± {sd:.2f} ({len(v)})"


print(f"| task | feedback | teacher | method | eq. 3 | eq. 3 from step {args.start} | final evaluation |")
print("|---|---:|---|---|---:|---:|---:|")
for (t, f, teacher, m), views in sorted(cells.items()):
    print(f"| {t} | {f} | {teacher} | {m} | " + " | ".join(fmt(v) for v in views) + " |")

# Seed by seed against the reference method, in the same row (task, feedback, teacher).
ref = {(t, f, teacher, s): curves[run] for run, (t, m, f, teacher, s) in meta.items() if m == args.against}
paired = defaultdict(list)
for run, (t, m, f, teacher, s) in meta.items():
    if m in (args.baseline, args.against) or (t, f, teacher, s) not in ref:
        continue
    paired[(t, f, teacher, m)].append(ratio(curves[run], ref[(t, f, teacher, s)], 0))
print()
# The median and range, not the mean: a ratio over a seed where the reference barely moved
# (cheetah PEBBLE at 50 labels: 0.10 of SAC) would dominate a mean.
print(f"| task | feedback | teacher | method | over {args.against}, same seed: median (range) | seeds ahead |")
print("|---|---:|---|---|---:|---:|")
for (t, f, teacher, m), v in sorted(paired.items()):
    spread = f"{statistics.median(v):.2f} ({min(v):.2f}–{max(v):.2f})"
    print(f"| {t} | {f} | {teacher} | {m} | {spread} | {sum(x > 1 for x in v)} of {len(v)} |")
