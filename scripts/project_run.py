#!/usr/bin/env python3
"""What a whole run would cost on this machine, projected by phase from a short one that got
past its first feedback round: `reed-local train --preset P --set num_train_steps=N`, then

    scripts/project_run.py RUN_DIR TOTAL_STEPS

RUN_DIR's config.toml must be the preset's but for num_train_steps; its metrics.jsonl's
`profile` line gives each phase's seconds, its `query` lines REED's SPR steps and time. Each
phase is priced per unit of the work that drives it and multiplied by the units of the whole
run (B-Pref's schedule: rounds every num_interact steps from the end of the unsupervised
phase until max_feedback labels are asked; REED's SPR steps per round as `reed::spr_steps`
counts them, 80 % of the replay × epochs ÷ batch). Prints a markdown table and the total.
"""
import json, math, pathlib, sys, tomllib

if len(sys.argv) != 3:
    sys.exit(__doc__)
run, total = pathlib.Path(sys.argv[1]), int(sys.argv[2])
cfg = tomllib.loads((run / "config.toml").read_text())
lines = [json.loads(l) for l in (run / "metrics.jsonl").read_text().splitlines() if l.strip()]
profile = [l for l in lines if l["kind"] == "profile"]
if not profile:
    sys.exit(f"{run}: no profile line (the run has not finished)")
phase = profile[-1]["phase_s"]
short = cfg["num_train_steps"]
seed = cfg["num_seed_steps"]
pb, reed = cfg.get("pebble"), cfg.get("reed")
unsup_end = seed + (pb["num_unsup_steps"] if pb else 0)
replay_cap = cfg.get("replay_capacity") or None

def replay(step, steps):
    return min(step, replay_cap or steps)

def rounds(steps):
    """The steps the feedback rounds begin at in a run of `steps`."""
    if not pb:
        return []
    n = math.ceil(pb["max_feedback"] / pb["reward_batch"])
    return [r for r in (unsup_end + k * pb["num_interact"] for k in range(n)) if r < steps]

def labels_after(k):
    return min((k + 1) * pb["reward_batch"], pb["max_feedback"])

def evaluations(steps):
    f = cfg["eval_frequency"]
    return (steps - 1) // f + 1  # every multiple before the last step, and the final one

queries = [l for l in lines if l["kind"] == "query"]
if pb and not queries:
    sys.exit(f"{run}: no feedback round yet: run it past its first round")
if reed:
    spr_steps_measured = sum(q["reed_steps"] for q in queries)
    # SPR steps a round on a replay of n: 80 % trains, `epochs` passes in batches (the
    # measured round gives the ratio, so the task's own epochs and batch need not be known).
    per_transition = queries[0]["reed_steps"] / math.floor(0.8 * replay(rounds(short)[0], short))
    cap = reed.get("max_steps_per_update") or math.inf
    spr_steps_full = sum(min(cap, per_transition * math.floor(0.8 * replay(r, total))) for r in rounds(total))

def units(steps, spr_steps):
    """Units of the work that drives each phase in a run of `steps`."""
    rs = rounds(steps)
    u = {
        "env": steps, "act": steps - seed, "other": steps,
        # The unsupervised phase's updates (SAC on the k-NN state entropy) are timed whole as
        # `state_entropy`; `sac` is the updates after it.
        "sac": max(0, steps - unsup_end), "state_entropy": max(0, min(steps, unsup_end) - seed),
        "evaluation": evaluations(steps),
        # A checkpoint follows each evaluation and writes the replay as it is then.
        "checkpoint": sum(replay(min(s, steps), steps)
                          for s in range(cfg["eval_frequency"], steps + cfg["eval_frequency"], cfg["eval_frequency"])),
    }
    if pb:
        u |= {
            "query": len(rs), "teacher": len(rs),
            # Reward training goes over every label so far, every epoch.
            "reward_training": sum(labels_after(k) for k in range(len(rs))),
            # Relabelling scores the whole replay.
            "relabel": sum(replay(r, steps) for r in rs),
        }
    if reed:
        u["spr"] = spr_steps
    return u

what = {
    "env": "env steps", "act": "actions drawn", "other": "steps", "sac": "SAC updates (learning)",
    "state_entropy": "unsupervised updates (SAC on the state entropy)", "evaluation": "evaluations",
    "checkpoint": "transitions written", "query": "rounds", "teacher": "rounds",
    "reward_training": "labels trained on", "relabel": "transitions relabelled", "spr": "SPR steps",
}
u_short = units(short, spr_steps_measured if reed else 0)
u_full = units(total, spr_steps_full if reed else 0)
print(f"{run.name}: {short} steps measured ({profile[-1]['wall_s']:.0f} s), projected to {total}\n")
print("| phase | measured s | unit | units measured | s per unit | units in the whole run | projected s | share |")
print("|---|---:|---|---:|---:|---:|---:|---:|")
rows, projected = [], 0.0
for name, secs in sorted(phase.items(), key=lambda kv: -kv[1]):
    n = u_short.get(name)
    if not n:
        rows.append((name, secs, "-", 0, 0.0, 0, secs))
        projected += secs
        continue
    per = secs / n
    p = per * u_full[name]
    projected += p
    rows.append((name, secs, what[name], n, per, u_full[name], p))
for name, secs, unit, n, per, nf, p in sorted(rows, key=lambda r: -r[6]):
    per_s = f"{per * 1e3:.3f} ms" if per < 1 else f"{per:.2f} s"
    print(f"| {name} | {secs:.1f} | {unit} | {n:.0f} | {per_s} | {nf:.0f} | {p:.1f} s ({p / 3600:.2f} h) | {p / projected:.1%} |")
print(f"\nprojected wall: {projected:.1f} s ({projected / 3600:.1f} h, {projected / 86400:.2f} days)")
