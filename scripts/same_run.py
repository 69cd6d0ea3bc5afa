#!/usr/bin/env python3
"""Whether two run directories are the same run: every metrics line but its timings
(wall_s, steps_per_s, *_ms, the profile's seconds; the commit, device and name of `start`:
one seed run under two names is one run), every
labels.log line as JSON (a writer may order the keys otherwise), and actor.safetensors byte
for byte but the commit in its header. For a refactor that must change no number:
the same preset and seed from the old binary and the new one.

    scripts/same_run.py runs/old/NAME runs/new/NAME
"""
import gzip, json, pathlib, sys

NOT_THE_RUNS_NUMBERS = ("wall_s", "steps_per_s", "phase_s", "commit", "device", "name")

def lines(run):
    out = []
    p = run / "metrics.jsonl"
    # (An archived run keeps it compressed: bench/archive.sh.)
    text = p.read_text() if p.exists() else gzip.open(run / "metrics.jsonl.gz", "rt").read()
    for l in text.splitlines():
        v = json.loads(l)
        out.append({k: x for k, x in v.items() if k not in NOT_THE_RUNS_NUMBERS and not k.endswith("_ms")})
    return out

a, b = map(pathlib.Path, sys.argv[1:3])
la, lb = lines(a), lines(b)
ok = True
if len(la) != len(lb):
    print(f"metrics: {len(la)} lines vs {len(lb)}"); ok = False
for i, (x, y) in enumerate(zip(la, lb)):
    if x != y:
        print(f"metrics line {i + 1} differs:\n  {x}\n  {y}"); ok = False; break
def labels(run):
    p = run / "labels.log"
    return [json.loads(l) for l in p.read_text().splitlines()] if p.exists() else None

if labels(a) != labels(b):
    print("labels.log differs"); ok = False
def actor(run):
    """The policy file as (header without the commit that wrote it, tensor bytes): two
    binaries' runs name two commits."""
    p = run / "actor.safetensors"
    if not p.exists():
        return None
    b = p.read_bytes()
    n = int.from_bytes(b[:8], "little")
    header = json.loads(b[8:8 + n])
    header.get("__metadata__", {}).pop("reed_commit", None)
    return header, b[8 + n:]

if actor(a) != actor(b):
    print("actor.safetensors differs"); ok = False
print(f"{len(la)} metrics lines, labels.log and actor.safetensors: " + ("the same run" if ok else "NOT the same run"))
sys.exit(0 if ok else 1)
