#!/bin/bash
# One distributed reed run on a Slurm allocation: the learner and the scripted teacher in
# the batch step (on the allocation's first node), and one actor a task, placed by `srun` on
# the allocation's nodes, each connecting to the learner over TCP and logging in with its own
# credentials (docs/trust.md: each actor may publish only as its own id). docs/cluster.md.
#
#   sbatch --nodes=3 --ntasks=6 --cpus-per-task=2 deploy/slurm/distributed.sbatch PRESET [NAME]
#
# Submit from the repository's root on the shared file system (the binaries and the runs
# directory must be reachable from every node). The environment, all optional:
#   REED_BIN    the binaries (default: $SLURM_SUBMIT_DIR/target/release)
#   REED_RUNS   the runs directory (default: $SLURM_SUBMIT_DIR/runs)
#   REED_PORT   the learner's TCP port (default: 20000 + the job id mod 20000, so two jobs on
#               one node do not collide)
#   REED_LEARNER_HOST  the name or address the actors reach the learner's node by (default: its
#               hostname; give an address where node names do not resolve)
#   REED_ENVS   environments each actor steps (default: its task's CPUs, else 1)
#   REED_SEED   the run's seed (default 0)
#SBATCH --job-name=reed-distributed
#SBATCH --output=reed-distributed-%j.out
set -euo pipefail

[ $# -ge 1 ] || { echo "usage: sbatch ... distributed.sbatch PRESET [NAME]" >&2; exit 2; }
preset=$1
submit=${SLURM_SUBMIT_DIR:-$PWD}
bin=${REED_BIN:-$submit/target/release}
runs=${REED_RUNS:-$submit/runs}
seed=${REED_SEED:-0}
port=${REED_PORT:-$((20000 + ${SLURM_JOB_ID:-0} % 20000))}
envs=${REED_ENVS:-${SLURM_CPUS_PER_TASK:-1}}
ntasks=${SLURM_NTASKS:?run this under sbatch (or salloc): SLURM_NTASKS is not set}
host=${REED_LEARNER_HOST:-$(hostname)}
for b in reed-learner reed-teacher reed-actor; do
  [ -x "$bin/$b" ] || { echo "distributed.sbatch: $bin/$b is missing (cargo build --release; or set REED_BIN)" >&2; exit 1; }
done
config=$(mktemp)
trap 'rm -f "$config"' EXIT
"$bin/reed-learner" preset "$preset" >"$config"
field() { sed -n "s/^$1 *= *\"\{0,1\}\([^\"]*\)\"\{0,1\} *$/\1/p" "$config" | head -1; }
name=${2:-$(field name)-s$seed}
run_dir="$runs/$name"
mkdir -p "$run_dir/logs"
# The run's own zenoh users: the learner, the teacher and actors a0 … a(N-1).
actor_ids=$(seq -s, -f 'a%g' 0 $((ntasks - 1)))
"$bin/reed-learner" credentials --run "$name" --actors "$actor_ids" --dir "$run_dir/zenoh" >/dev/null
endpoint="tcp/$host:$port"
echo "distributed.sbatch: $name on $SLURM_JOB_NODELIST: learner at $endpoint, $ntasks actors ($envs envs each); logs in $run_dir/logs/"

"$bin/reed-learner" serve --preset "$preset" --name "$name" --seed "$seed" --runs-dir "$runs" \
  --listen "tcp/0.0.0.0:$port" "--zenoh-config=$run_dir/zenoh/learner.json5" \
  >"$run_dir/logs/learner.out" 2>"$run_dir/logs/learner.log" &
learner=$!
pids=()
if [ "$(field reward)" = learned ]; then
  eps=()
  [ "$(field bpref_eps_squared)" = true ] && eps=(--bpref-eps-squared)
  "$bin/reed-teacher" serve --run "$name" --kind "$(field teacher)" --seed $((seed + 7)) "${eps[@]}" \
    --connect "$endpoint" "--zenoh-config=$run_dir/zenoh/teacher.json5" 2>"$run_dir/logs/teacher.log" &
  pids+=($!)
fi
# One actor a task, wherever Slurm places it; the task's rank is its id. `--overlap`: the
# batch step's learner keeps running on the first node's share.
srun --overlap --kill-on-bad-exit=0 --ntasks="$ntasks" bash -c '
  echo "distributed.sbatch: actor a$SLURM_PROCID on $(hostname)"
  exec "$0" run --run "$1" --id "a$SLURM_PROCID" --envs "$2" --seed $(( $3 * 1000 + 100 * SLURM_PROCID )) \
    --connect "$4" "--zenoh-config=$5/zenoh/actor-a$SLURM_PROCID.json5" 2>"$5/logs/actor-$SLURM_PROCID.log"
' "$bin/reed-actor" "$name" "$envs" "$seed" "$endpoint" "$run_dir" &
pids+=($!)

status=0
wait "$learner" || status=$?
# The learner tells its actors to stop; the teacher serves until told.
sleep 1
for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
if [ "$status" -ne 0 ]; then
  echo "distributed.sbatch: the learner failed (exit $status); its log ends:" >&2
  tail -n 20 "$run_dir/logs/learner.log" >&2
  exit "$status"
fi
cat "$run_dir/logs/learner.out"
echo "distributed.sbatch: $name finished: $run_dir"
