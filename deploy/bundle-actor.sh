#!/usr/bin/env bash
# An actor for other hosts: a tarball with reed-actor and the MuJoCo library it loads, found
# through an $ORIGIN-relative rpath, so it runs from any directory of any Linux x86_64 host
# with glibc (the version it needs is printed and written in the bundle's README). Nothing
# else is needed there: the environments' models are compiled into the binary.
#
#   deploy/bundle-actor.sh [--binary PATH] [--out FILE.tar.gz] [--task SPEC.toml ...]
#     --binary  an already built reed-actor (default: cargo build --release -p reed-actor)
#     --out     default: target/reed-actor-VERSION-x86_64-linux.tar.gz
#     --task    a task file (docs/your-own-task.md) to carry: its spec's whole directory goes
#               into the bundle's tasks/DIR/ (repeatable)
#
# On the actor host: tar xzf reed-actor-*.tar.gz && reed-actor-*/bin/reed-actor run ...
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
PATCHELF_VERSION=0.19.3.0
MUJOCO_VERSION=3.17.0
binary="" out="" tasks=()
while [ $# -gt 0 ]; do
  case "$1" in
    --binary) binary=${2:?--binary needs a path}; shift 2 ;;
    --out) out=${2:?--out needs a path}; shift 2 ;;
    --task) tasks+=("${2:?--task needs a task file}"); shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "bundle-actor.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
say() { echo "[bundle] $*" >&2; }
version=$(sed -n 's/^version = "\(.*\)"$/\1/p' Cargo.toml | head -n 1)
name="reed-actor-$version-x86_64-linux"
out=${out:-target/$name.tar.gz}
mj="third_party/mujoco/lib/libmujoco.so.$MUJOCO_VERSION"
[ -f "$mj" ] || { echo "bundle-actor.sh: $mj is missing: run deploy/setup.sh --actor first" >&2; exit 1; }
if [ -z "$binary" ]; then
  cargo build --release --locked -q -p reed-actor
  binary=target/release/reed-actor
fi
[ -x "$binary" ] || { echo "bundle-actor.sh: $binary is not an executable" >&2; exit 1; }

# patchelf rewrites the binary's RUNPATH (the build tree's absolute third_party/ path) to
# $ORIGIN/../lib; from PyPI's patchelf wheel when it is not installed.
patchelf=$(command -v patchelf || true)
if [ -z "$patchelf" ]; then
  patchelf="third_party/tools/patchelf-$PATCHELF_VERSION"
  if [ ! -x "$patchelf" ]; then
    say "fetching patchelf==$PATCHELF_VERSION from PyPI"
    tmp=$(mktemp -d)
    python3 -m pip download --quiet --no-cache-dir --no-deps --only-binary=:all: "patchelf==$PATCHELF_VERSION" -d "$tmp" >&2
    mkdir -p third_party/tools
    python3 - "$tmp"/patchelf-*.whl "$patchelf" <<'PY'
import sys, zipfile, os
wheel, dest = sys.argv[1], sys.argv[2]
with zipfile.ZipFile(wheel) as z:
    member = next(n for n in z.namelist() if n.endswith(".data/scripts/patchelf"))
    with z.open(member) as src, open(dest + ".part", "wb") as dst:
        dst.write(src.read())
os.chmod(dest + ".part", 0o755)
os.replace(dest + ".part", dest)
PY
    rm -rf "$tmp"
  fi
fi

stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
b="$stage/$name"
mkdir -p "$b/bin" "$b/lib"
cp "$binary" "$b/bin/reed-actor"
cp "$mj" "$b/lib/"
# Debug info is for the build host; the bundle carries symbols enough for a backtrace.
strip --strip-debug "$b/bin/reed-actor"
"$patchelf" --set-rpath '$ORIGIN/../lib' "$b/bin/reed-actor"
rpath=$(readelf -d "$b/bin/reed-actor" | sed -n 's/.*(RUNPATH).*\[\(.*\)\]/\1/p')
[ "$rpath" = '$ORIGIN/../lib' ] || { echo "bundle-actor.sh: RUNPATH is '$rpath'" >&2; exit 1; }
glibc=$(objdump -T "$b/bin/reed-actor" "$b/lib/libmujoco.so.$MUJOCO_VERSION" | grep -o 'GLIBC_[0-9.]*' |
  sed 's/GLIBC_//' | sort -t. -k1,1n -k2,2n -k3,3n -u | tail -n 1)
cp deploy/multihost/client.json5 "$b/client.json5"
# Task files: each spec's directory (its model, includes and meshes beside it), checked first
# by the binary itself, so a bundle never carries a task its actor cannot load.
task_lines=""
for spec in "${tasks[@]}"; do
  spec=${spec#file:}
  [ -f "$spec" ] || { echo "bundle-actor.sh: --task $spec: no such file" >&2; exit 1; }
  "$binary" random --task "file:$spec" --episodes 1 >/dev/null ||
    { echo "bundle-actor.sh: --task $spec: reed-actor cannot step it (above)" >&2; exit 1; }
  dir=$(basename "$(cd "$(dirname "$spec")" && pwd)")
  mkdir -p "$b/tasks"
  [ -e "$b/tasks/$dir" ] && { echo "bundle-actor.sh: two task files in directories named $dir" >&2; exit 1; }
  cp -r "$(dirname "$spec")" "$b/tasks/$dir"
  task_lines="$task_lines  bin/reed-actor run --task file:tasks/$dir/$(basename "$spec") --run RUN ...
"
  say "task: $spec -> tasks/$dir/"
done
cat >"$b/README.txt" <<EOF
reed-actor $version for Linux x86_64 (glibc $glibc or newer), with MuJoCo $MUJOCO_VERSION.

  bin/reed-actor run --run RUN --id HOST-a0 --seed 2000 --envs 4 \\
      --zenoh-config client.json5 --connect tls/ROUTER_HOST:7447

client.json5: set the CA (the run's certs/ca.pem) and the actor's password from the router's
credentials.txt, and keep it readable by you only (chmod 600). Without --task the actor asks
the learner which task the run is. \`bin/reed-actor random --task walker-walk --episodes 1\`
checks the host without a network.
EOF
if [ -n "$task_lines" ]; then
  cat >>"$b/README.txt" <<EOF

Task files carried (tasks/): give the actor its copy with --task, since the learner's path
to it is its own host's (the learner takes any copy with the same contents):

$task_lines
EOF
fi
mkdir -p "$(dirname "$out")"
tar -C "$stage" -czf "$out.part" "$name"
mv "$out.part" "$out"
say "$out: $(du -h "$out" | cut -f1) (needs glibc $glibc)"
echo "$out"
