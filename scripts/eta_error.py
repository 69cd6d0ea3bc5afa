#!/usr/bin/env python3
"""How far a run's printed ETA was from the time it really had left: for a run that went from
its start to its end in one attempt (no `resume` line), each progress line's `ETA` against the
wall from that step to the end, read off metrics.jsonl (each `train_episode` line's wall_s)
and the run's log (reed-exp's `<out>/logs/<run>.log`). Prints the error at 25, 50 and 75 %
of the run (ETA / true remaining - 1: negative is optimistic).

    scripts/eta_error.py RUN_DIR LOG [RUN_DIR LOG ...]
"""
import gzip, json, pathlib, re, sys

LINE = re.compile(r"step (\d+)/(\d+) .*\| ETA (?:(\d+)h)?(\d+)m(\d+)s")

def metrics(run):
    p = run / "metrics.jsonl"
    text = p.read_text() if p.exists() else gzip.open(run / "metrics.jsonl.gz", "rt").read()
    return [json.loads(l) for l in text.splitlines()]

def errors(run, log):
    m = metrics(run)
    if any(v["kind"] == "resume" for v in m):
        return None, "resumed: its ETA spans attempts"
    wall = {v["step"]: v["wall_s"] for v in m if v["kind"] == "train_episode"}
    end = max(v.get("wall_s", 0) for v in m if "wall_s" in v)
    etas = {}
    for l in log.read_text().splitlines():
        g = LINE.search(l)
        if g:
            step, total = int(g[1]), int(g[2])
            etas[step] = (int(g[3] or 0) * 3600 + int(g[4]) * 60 + int(g[5]), total)
    out = {}
    for frac in (0.25, 0.5, 0.75):
        cands = [s for s in etas if s in wall and s >= frac * etas[s][1]]
        if not cands:
            continue
        s = min(cands)
        left = end - wall[s]
        out[frac] = (s, etas[s][0], left, etas[s][0] / left - 1 if left > 0 else float("nan"))
    return out, None

args = sys.argv[1:]
if not args or len(args) % 2:
    sys.exit(__doc__)
print("| run | at 25 % | at 50 % | at 75 % |\n|---|---:|---:|---:|")
for run, log in zip(args[::2], args[1::2]):
    run, log = pathlib.Path(run), pathlib.Path(log)
    out, why = errors(run, log)
    if out is None:
        print(f"| {run.name} | {why} | | |")
        continue
    cells = [f"{e:+.0%} (ETA {eta / 60:.0f} min, left {left / 60:.0f})" if f in out else "–"
             for f in (0.25, 0.5, 0.75) for (s, eta, left, e) in [out.get(f, (0, 0, 1, 0))]]
    print(f"| {run.name} | " + " | ".join(cells) + " |")
