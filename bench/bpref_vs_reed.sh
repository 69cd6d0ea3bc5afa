#!/usr/bin/env bash
# reed-local against B-Pref's own code on the same work: train_PEBBLE.py (suite `pebble`, 12k
# steps: 1000 seed, 4000 unsupervised, 100 oracle labels in rounds of 20) or train_SAC.py
# (suite `sac`, 6k steps), cheetah-run at the quick preset's sizes (2 × 256, batch 256), no
# evaluation inside the run, one thread each, one process at a time, alternated B-Pref, reed,
# B-Pref, reed, … Prints each pair's whole-process wall time and steps/s and reed's speed-up
# (B-Pref wall / reed wall) as min / median / max, with the commit.
#   bench/bpref_setup.sh                     (once: B-Pref's source and venv in third_party/)
#   bench/bpref_vs_reed.sh pebble|sac [PAIRS]   (default 3 pairs; run it on an idle machine)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
suite=${1:?usage: bench/bpref_vs_reed.sh pebble|sac [PAIRS]} pairs=${2:-3}
[ -e third_party/bpref-venv/.complete ] || { echo "bpref_vs_reed.sh: run bench/bpref_setup.sh first" >&2; exit 1; }
cargo build --release --locked -q -p reed-local
out=${BENCH_OUT:-runs/bpref_bench}/$suite-$(date +%Y%m%dT%H%M%S)
mkdir -p "$out"
python3 - "$suite" "$pairs" "$out" "$(git rev-parse --short=12 HEAD)" <<'PY'
import json, os, statistics, subprocess, sys, time
suite, pairs, out, commit = sys.argv[1], int(sys.argv[2]), os.path.abspath(sys.argv[3]), sys.argv[4]
root = os.getcwd()
# B-Pref's hydra overrides giving the numbers `reed-learner resolve --config
# bench/configs/bpref-<suite>.toml` prints (Table 4's SAC for cheetah at 2 × 256, batch 256).
sizes = [
    "env=cheetah_run", "device=cpu", "seed=0", "agent.params.batch_size=256",
    "agent.params.actor_lr=0.001", "agent.params.critic_lr=0.001", "agent.params.alpha_lr=0.0001",
    "agent.params.discount=0.99", "agent.params.critic_tau=0.005", "agent.params.init_temperature=0.1",
    "agent.params.critic_target_update_frequency=2", "agent.params.actor_update_frequency=1",
    "diag_gaussian_actor.params.hidden_dim=256", "diag_gaussian_actor.params.hidden_depth=2",
    "double_q_critic.params.hidden_dim=256", "double_q_critic.params.hidden_depth=2",
    "eval_frequency=1000000", "num_eval_episodes=1",
]
suites = {
    "pebble": (12000, "train_PEBBLE.py", sizes + [
        "num_train_steps=12000", "num_seed_steps=1000", "num_unsup_steps=4000", "num_interact=5000",
        "max_feedback=100", "reward_batch=20", "segment=50", "ensemble_size=3", "feed_type=1",
        "large_batch=10", "reward_update=200", "reward_lr=0.0003", "reset_update=100", "topK=5",
        "activation=tanh", "label_margin=0.0", "reward_schedule=0", "gradient_update=1",
        "teacher_beta=-1", "teacher_gamma=1", "teacher_eps_mistake=0", "teacher_eps_skip=0",
        "teacher_eps_equal=0"]),
    "sac": (6000, "train_SAC.py", sizes + ["num_train_steps=6000", "num_seed_steps=1000", "num_unsup_steps=0"]),
}
steps, script, overrides = suites[suite]
env = dict(os.environ, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1", PYTHONDONTWRITEBYTECODE="1")

def timed(cmd, log, cwd):
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    with open(log + ".out", "w") as o, open(log + ".err", "w") as e:
        p = subprocess.Popen(cmd, stdout=o, stderr=e, env=env, cwd=cwd)
        _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    rc = os.waitstatus_to_exitcode(status)
    if rc != 0:
        sys.exit(f"bpref_vs_reed.sh: {cmd[0]} exited {rc}; see {log}.err")
    return dict(wall_s=wall, user_s=ru.ru_utime, sys_s=ru.ru_stime, load_before=load)

runs = []
for i in range(pairs):
    b = timed([f"{root}/third_party/bpref-venv/bin/python", script, *overrides, f"hydra.run.dir={out}/bpref-{i}"],
              f"{out}/bpref-{i}", f"{root}/third_party/bpref-src")
    r = timed([f"{root}/target/release/reed-local", "train", "--config", f"{root}/bench/configs/bpref-{suite}-{steps // 1000}k.toml",
               "--runs-dir", f"{out}/reed-{i}"], f"{out}/reed-{i}", root)
    runs.append(dict(bpref=b, reed=r))
    print(f"pair {i}: B-Pref {b['wall_s']:.1f} s, reed {r['wall_s']:.1f} s, speed-up {b['wall_s'] / r['wall_s']:.2f}", file=sys.stderr)
json.dump(dict(suite=suite, steps=steps, commit=commit, runs=runs), open(f"{out}/results.json", "w"), indent=1)
print(f"{suite}: {steps} steps, cheetah-run, quick sizes, 1 thread, alternated; reed at {commit}; results in {out}\n")
print("| pair | B-Pref wall | reed wall | B-Pref steps/s | reed steps/s | reed speed-up | load before (B-Pref, reed) |")
print("|---:|---:|---:|---:|---:|---:|---|")
for i, p in enumerate(runs):
    b, r = p["bpref"], p["reed"]
    print(f"| {i} | {b['wall_s']:.1f} s | {r['wall_s']:.1f} s | {steps / b['wall_s']:.1f} | {steps / r['wall_s']:.1f} | "
          f"{b['wall_s'] / r['wall_s']:.2f} | {b['load_before']:.2f}, {r['load_before']:.2f} |")
s = sorted(p["bpref"]["wall_s"] / p["reed"]["wall_s"] for p in runs)
print(f"\nspeed-up min / median / max: {s[0]:.2f} / {statistics.median(s):.2f} / {s[-1]:.2f}")
PY
