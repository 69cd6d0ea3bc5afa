#!/usr/bin/env bash
# Sets up what is missing, builds, and runs a distributed job on this machine: the learner,
# a scripted teacher and N actors as separate processes talking over zenoh on loopback.
#
#   deploy/run_local.sh [CONFIG.toml] [--preset NAME] [--actors N] [--name NAME] [--seed S]
#                       [--port P] [--runs-dir DIR] [--teacher KIND|human|external]
#                       [--human [--page-port P] [--no-wait]] [--force] [--set KEY=VALUE ...]
#
# `--set KEY=VALUE` (repeatable) overrides one key of the config, checked like the file.
# A run directory that holds a run already (runs/<name>/metrics.jsonl) is refused: give
# another `--name` (a `--seed` goes into the default name), or `--force` to start it over.
# `--human`: people answer the queries in a browser instead of the scripted teacher; the
# URL (with its access token) is printed at start. The labelling page is on loopback, port
# 8737 unless `--page-port` says otherwise; labels are kept in runs/<name>/human/. The run
# stands still while a query is out, so a person's labels land where the schedule asked for
# them (`--no-wait`: SAC goes on meanwhile, as with a scripted teacher).
# `--teacher KIND`: the scripted teacher (oracle, mistake, noisy, skip, myopic, equal; the
# preset's by default); `--teacher human` is `--human`; `--teacher external`: no teacher is
# started — the learner, the actors and the run's credentials are, and the line to start your
# own teacher (docs/teacher-protocol.md) is printed; the run stands still while a query is out
# (unless `--no-wait`), so the labels wait for your teacher.
# A learned-reward run that ends with no label used exits 3 (docs/teachers.md).
# REED_BIN=DIR: use the binaries in DIR as they are (no set-up, no build), e.g. target/debug.
#
# Default job: preset quick/cheetah-run/reed-contrastive/100/oracle with one actor (10-14
# minutes here). `--preset tiny` is tiny/cheetah-run/reed-contrastive/50/oracle (well under 5
# minutes). `reed-learner presets` lists every preset. The run ends with a table of
# evaluation returns and a summary; runs/<name>/ keeps metrics.jsonl, labels.log,
# actor.safetensors, curve.svg and every process's log (logs/). Ctrl-C stops all processes.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

config="" preset="" actors=1 name="" seed="" port="" runs_dir=runs human=0 external=0 wait=1 page_port=8737 force=() sets=()
while [ $# -gt 0 ]; do
  case "$1" in
    --preset) preset=$2; shift 2 ;;
    --actors) actors=$2; shift 2 ;;
    --name) name=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --port) port=$2; shift 2 ;;
    --runs-dir) runs_dir=$2; shift 2 ;;
    --human) human=1; shift ;;
    --teacher)
      case "${2:-}" in
        human) human=1 ;;
        external) external=1 ;;
        oracle|mistake|noisy|skip|myopic|equal) sets+=(--set "pebble.teacher=$2") ;;
        *) echo "run_local.sh: --teacher '${2:-}': one of oracle, mistake, noisy, skip, myopic, equal, human, external" >&2; exit 2 ;;
      esac
      shift 2 ;;
    --no-wait) wait=0; shift ;;
    --set) sets+=(--set "$2"); shift 2 ;;
    --force) force=(--force); shift ;;
    --page-port) page_port=$2; shift 2 ;;
    -h|--help) sed -n '2,29p' "$0"; exit 0 ;;
    -*) echo "run_local.sh: unknown argument '$1'" >&2; exit 2 ;;
    *) config=$1; shift ;;
  esac
done
if [ -n "$config" ] && [ -n "$preset" ]; then
  echo "run_local.sh: give a CONFIG or a --preset, not both" >&2; exit 2
fi
case "$preset" in
  "") [ -z "$config" ] && preset=quick/cheetah-run/reed-contrastive/100/oracle ;;
  tiny) preset=tiny/cheetah-run/reed-contrastive/50/oracle ;;
  quick) preset=quick/cheetah-run/reed-contrastive/100/oracle ;;
esac
[[ "$actors" =~ ^[1-9][0-9]*$ ]] || { echo "run_local.sh: --actors must be a positive integer" >&2; exit 2; }
if [ "$human" = 1 ] && [ "$external" = 1 ]; then
  echo "run_local.sh: --human and --teacher external each name the run's teacher: give one" >&2; exit 2
fi

if [ -n "${REED_BIN:-}" ]; then
  bin=$REED_BIN
  for b in reed-learner reed-actor reed-teacher reed-report; do
    [ -x "$bin/$b" ] || { echo "run_local.sh: REED_BIN=$bin has no $b" >&2; exit 2; }
  done
else
  deploy/setup.sh
  cargo build --release --locked -q -p reed-learner -p reed-actor -p reed-teacher -p reed-local -p reed-tools
  bin="${CARGO_TARGET_DIR:-target}/release"
fi

# Resolve the config once (the learner validates it and names any bad field).
resolved=$(mktemp)
trap 'rm -f "$resolved"' EXIT
if [ -n "$preset" ]; then
  "$bin/reed-learner" preset "$preset" >"$resolved"
else
  cp "$config" "$resolved"
fi
# Who labels is not the config's to say: `pebble.teacher` names the scripted teacher a run
# would start, and each label's line in labels.log names the teacher that gave it (a
# person's `human:<labeller>`, your own teacher's id), which is what reports file runs under.
if [ ${#sets[@]} -gt 0 ]; then
  "$bin/reed-learner" resolve --config "$resolved" "${sets[@]}" >"$resolved.set"
  mv "$resolved.set" "$resolved"
fi
field() { sed -n "s/^$1 *= *\"\{0,1\}\([^\"]*\)\"\{0,1\} *$/\1/p" "$resolved" | head -1; }
# A seed given here goes into the default name: two seeds never share a run directory.
if [ -z "$name" ]; then
  name=$(field name)
  [ -n "$seed" ] && name="$name-s$seed"
fi
seed=${seed:-$(field seed)}
seed=${seed:-0}
task=$(field task)
teacher=$(field teacher)
reward=$(field reward)
if { [ "$human" = 1 ] || [ "$external" = 1 ]; } && [ "$reward" != learned ]; then
  echo "run_local.sh: --human and --teacher external need a run that learns its reward (this one uses the true reward)" >&2; exit 2
fi
# PPO rounds step `n_envs` envs in all: each actor takes its share.
"$bin/reed-learner" resolve --config "$resolved" >"$resolved.full"
n_envs=$(sed -n 's/^n_envs *= *\([0-9]*\) *$/\1/p' "$resolved.full" | head -1)
rm -f "$resolved.full"
n_envs=${n_envs:-$actors}
if [ "$n_envs" -lt "$actors" ]; then
  echo "run_local.sh: the run steps $n_envs envs per round; --actors $actors leaves some without one" >&2; exit 2
fi

if [ -z "$port" ]; then
  # A free loopback port.
  for _ in $(seq 50); do
    port=$((20000 + RANDOM % 20000))
    (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null || break
  done
fi
endpoint="tcp/127.0.0.1:$port"
run_dir="$runs_dir/$name"
if [ -e "$run_dir/metrics.jsonl" ] && [ ${#force[@]} = 0 ]; then
  echo "run_local.sh: $run_dir holds a run already: give another --name, or --force to start it over" >&2
  exit 2
fi
mkdir -p "$run_dir/logs"

pids=()
stop_all() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap 'echo; echo "run_local.sh: stopping"; stop_all; rm -f "$resolved"; exit 130' INT TERM

[ "$human" = 1 ] && teacher=human
[ "$external" = 1 ] && teacher=external
# This run's own zenoh users (docs/trust.md): the learner, the teacher and each actor id log in
# with their own password; the learner accepts only them and lets each publish only its own keys.
actor_ids=$(seq -s, -f 'a%g' 0 $((actors - 1)))
"$bin/reed-learner" credentials --run "$name" --actors "$actor_ids" --dir "$run_dir/zenoh" >/dev/null
zc() { echo "--zenoh-config=$run_dir/zenoh/$1.json5"; }
echo "run_local.sh: $name ($task), learner on $endpoint, $actors actor(s) with $n_envs env(s), teacher ${teacher:-none}; logs in $run_dir/logs/"
# A person's labels take minutes: the run stands still while a query is out (unless --no-wait).
wait_flag=()
{ [ "$human" = 1 ] || [ "$external" = 1 ]; } && [ "$wait" = 1 ] && wait_flag=(--wait-for-labels)
"$bin/reed-learner" serve --config "$resolved" --name "$name" --seed "$seed" --runs-dir "$runs_dir" "${force[@]}" "${wait_flag[@]}" \
  --listen "$endpoint" "$(zc learner)" >"$run_dir/logs/learner.out" 2> >(tee "$run_dir/logs/learner.log" | grep --line-buffered '^\[' >&2) &
learner=$!
pids+=("$learner")
if [ "$reward" = learned ] && [ "$external" = 1 ]; then
  echo "run_local.sh: no teacher started (--teacher external); start yours against this run:"
  echo "  run:         $name"
  echo "  connect:     $endpoint"
  echo "  credentials: $run_dir/zenoh/teacher.json5  (zenoh config with the teacher role's login)"
  echo "  e.g.: third_party/zenoh-venv/bin/python examples/python_teacher.py --run $name --connect $endpoint --zenoh-config $run_dir/zenoh/teacher.json5"
  echo "run_local.sh: the learner stands still while a query is out$([ "$wait" = 1 ] || echo ' (no: --no-wait)'); docs/teacher-protocol.md"
elif [ "$reward" = learned ] && [ "$human" = 1 ]; then
  # teacher.out will hold the page's token: made private before anything is written to it.
  (umask 077 && : >"$run_dir/logs/teacher.out")
  "$bin/reed-teacher" serve --run "$name" --human --page "127.0.0.1:$page_port" --state-dir "$run_dir/human" \
    --connect "$endpoint" "$(zc teacher)" >"$run_dir/logs/teacher.out" 2>"$run_dir/logs/teacher.log" &
  pids+=($!)
  for _ in $(seq 300); do
    grep -q '^label at ' "$run_dir/logs/teacher.out" 2>/dev/null && break
    kill -0 "${pids[-1]}" 2>/dev/null || { echo "run_local.sh: the human teacher failed:" >&2; tail -n 5 "$run_dir/logs/teacher.log" >&2; stop_all; exit 1; }
    sleep 0.1
  done
  url=$(sed -n 's/^label at //p' "$run_dir/logs/teacher.out" | head -1)
  if [ -z "$url" ]; then
    echo "run_local.sh: the human teacher printed no URL in 30 s; its log:" >&2
    tail -n 5 "$run_dir/logs/teacher.log" >&2; stop_all; exit 1
  fi
  echo "run_local.sh: open this page to label (queries appear as the learner asks):"
  echo "  $url"
elif [ "$reward" = learned ]; then
  # The threshold rule the config names (B-Pref's ε² after the first round for PEBBLE).
  eps_squared=()
  [ "$(field bpref_eps_squared)" = true ] && eps_squared=(--bpref-eps-squared)
  "$bin/reed-teacher" serve --run "$name" --kind "$teacher" --seed $((seed + 7)) "${eps_squared[@]}" \
    --connect "$endpoint" "$(zc teacher)" 2>"$run_dir/logs/teacher.log" &
  pids+=($!)
fi
for ((i = 0; i < actors; i++)); do
  envs=$((n_envs / actors + (i < n_envs % actors ? 1 : 0)))
  "$bin/reed-actor" run --run "$name" --task "$task" --id "a$i" --envs "$envs" --seed $((seed * 1000 + 100 * i)) \
    --connect "$endpoint" "$(zc "actor-a$i")" 2>"$run_dir/logs/actor-$i.log" &
  pids+=($!)
done

status=0
wait "$learner" || status=$?
# The learner tells actors to stop; the teacher serves until told.
sleep 1
stop_all
if [ "$status" -eq 3 ]; then
  # The learner's own loud line says why (no label was used); the run's files are kept.
  cat "$run_dir/logs/learner.out"
  echo "run_local.sh: FAILED: the run learned its reward from no preferences; the teacher's answers: $run_dir/logs/learner.log ('bad answer dropped')" >&2
  exit 3
fi
if [ "$status" -ne 0 ]; then
  echo "run_local.sh: the learner failed (exit $status); its log:" >&2
  tail -n 20 "$run_dir/logs/learner.log" >&2
  exit "$status"
fi
cat "$run_dir/logs/learner.out"
# The learner writes data only; the plot is reed-report's (tools/, no libtorch).
"$bin/reed-report" plot "$run_dir" --title "$name ($task)" >/dev/null 2>"$run_dir/logs/plot.log" ||
  { echo "run_local.sh: plotting failed:" >&2; cat "$run_dir/logs/plot.log" >&2; exit 1; }
labels=$( [ -f "$run_dir/labels.log" ] && wc -l <"$run_dir/labels.log" || echo 0)
echo "run_local.sh: done; labels on disk: $labels; metrics: $run_dir/metrics.jsonl; plot: $run_dir/curve.svg"
