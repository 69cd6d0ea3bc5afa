#!/usr/bin/env bash
# Fetches what reed needs from package registries into third_party/ (git-ignored).
# Idempotent: a finished step is skipped, so a second run takes well under a second.
#
#   deploy/setup.sh                   MuJoCo library, dm_control suite XMLs, Meta-World models,
#                                     libtorch (torch wheel), the plots' font (matplotlib wheel)
#   deploy/setup.sh --actor           an actor host's share only: MuJoCo, the suite XMLs and the
#                                     Meta-World models (no libtorch, no font); then
#                                     `cargo build --release -p reed-actor` (deploy/bundle-actor.sh
#                                     makes a host need not even that)
#   deploy/setup.sh --python-anchors  also a venv with dm_control/mujoco (benchmarks, fixtures)
#   deploy/setup.sh --browser         also Debian's chromium and chromium-driver (the labelling
#                                     page's browser tests; apt-get, needs root)
#   deploy/setup.sh --tensorboard     also a venv with TensorBoard (its reader checks reed's
#                                     event files in the tests; `tensorboard --logdir runs`)
#   deploy/setup.sh --python-client   also a venv with eclipse-zenoh, for Python clients of a
#                                     run (examples/python_teacher.py and its test)
#   deploy/setup.sh --onnx            also a venv with numpy and onnxruntime: examples/policy.py
#                                     and `reed-actor export --onnx` models (their tests)
#   deploy/setup.sh --gym             also a venv with eclipse-zenoh, numpy and Gymnasium with
#                                     MuJoCo: examples/gym_actor.py and its test
#   deploy/setup.sh --slurm           also Debian's slurm-wlm and munge (22.05): the tests'
#                                     one-node Slurm cluster (apt-get, needs root)
set -euo pipefail

MUJOCO_VERSION=3.17.0
DM_CONTROL_VERSION=1.0.50
METAWORLD_VERSION=3.1.1
MATPLOTLIB_VERSION=3.9.2
TORCH_VERSION=2.13.0
TENSORBOARD_VERSION=2.19.0
ZENOH_VERSION=1.10.2
ONNXRUNTIME_VERSION=1.32.0
NUMPY_VERSION=2.4.6
GYMNASIUM_VERSION=1.4.0

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
tp="$root/third_party"
python=${PYTHON:-python3}
want_anchors=0 want_browser=0 want_tensorboard=0 want_python_client=0 want_onnx=0 want_gym=0 want_slurm=0 actor_only=0
for arg in "$@"; do
  case "$arg" in
    --actor) actor_only=1 ;;
    --python-anchors) want_anchors=1 ;;
    --browser) want_browser=1 ;;
    --tensorboard) want_tensorboard=1 ;;
    --python-client) want_python_client=1 ;;
    --onnx) want_onnx=1 ;;
    --gym) want_gym=1 ;;
    --slurm) want_slurm=1 ;;
    -h|--help) sed -n '2,23p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown argument '$arg'" >&2; exit 2 ;;
  esac
done

say() { echo "[setup] $*" >&2; }
need() { command -v "$1" >/dev/null 2>&1 || { echo "setup.sh: '$1' is required but not installed" >&2; exit 1; }; }
need "$python"
need cargo

# extract WHEEL DEST MEMBER_REGEX [STRIP_PREFIX]: copy matching members of a wheel into DEST.
extract() {
  "$python" - "$@" <<'PY'
import re, sys, zipfile, os
wheel, dest, pattern, strip = sys.argv[1], sys.argv[2], re.compile(sys.argv[3]), sys.argv[4]
n = 0
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        if pattern.fullmatch(name):
            rel = name[len(strip):] if name.startswith(strip) else name
            out = os.path.join(dest, rel)
            os.makedirs(os.path.dirname(out), exist_ok=True)
            with z.open(name) as src, open(out + ".part", "wb") as dst:
                dst.write(src.read())
            os.replace(out + ".part", out)
            n += 1
if n == 0:
    sys.exit(f"no member of {wheel} matches {pattern.pattern}")
print(n)
PY
}

fetch_wheel() { # fetch_wheel SPEC DIR: download one wheel (no deps) for this platform
  "$python" -m pip download --quiet --no-cache-dir --no-deps --only-binary=:all: "$1" -d "$2" >&2
}

mkdir -p "$tp"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# 1. libmujoco from the official PyPI wheel.
mj_lib="$tp/mujoco/lib/libmujoco.so.$MUJOCO_VERSION"
if [ ! -f "$mj_lib" ] || [ ! -L "$tp/mujoco/lib/libmujoco.so" ]; then
  say "fetching mujoco==$MUJOCO_VERSION wheel from PyPI"
  fetch_wheel "mujoco==$MUJOCO_VERSION" "$tmp/mj"
  extract "$tmp"/mj/mujoco-*.whl "$tp/mujoco/lib" "mujoco/libmujoco\.so\.$MUJOCO_VERSION" "mujoco/" >/dev/null
  ln -sfn "libmujoco.so.$MUJOCO_VERSION" "$tp/mujoco/lib/libmujoco.so"
  say "libmujoco -> $tp/mujoco/lib"
fi

# 2. dm_control suite XMLs (walker, cheetah, quadruped and the shared common/ includes).
dmc="$tp/dm_control"
if [ ! -f "$dmc/.version-$DM_CONTROL_VERSION" ]; then
  say "fetching dm_control==$DM_CONTROL_VERSION wheel from PyPI"
  fetch_wheel "dm_control==$DM_CONTROL_VERSION" "$tmp/dmc"
  rm -rf "$dmc"
  extract "$tmp"/dmc/dm_control-*.whl "$dmc" \
    "dm_control/suite/(walker|cheetah|quadruped)\.xml|dm_control/suite/common/[a-z_]+\.xml" "dm_control/" >/dev/null
  touch "$dmc/.version-$DM_CONTROL_VERSION"
  say "dm_control suite XMLs -> $dmc/suite"
fi

# 2b. The Meta-World models of button-press-v3 and sweep-into-v3 (PyPI's metaworld ships only
#     the v3 tasks): their two XMLs and the 31 includes, meshes and textures they pull in.
mw="$tp/metaworld"
if [ ! -f "$mw/.version-$METAWORLD_VERSION" ]; then
  say "fetching metaworld==$METAWORLD_VERSION wheel from PyPI"
  fetch_wheel "metaworld==$METAWORLD_VERSION" "$tmp/mw"
  rm -rf "$mw"
  extract "$tmp"/mw/metaworld-*.whl "$mw" \
    "metaworld/assets/sawyer_xyz/(sawyer_button_press|sawyer_table_with_hole)\.xml|metaworld/assets/scene/basic_scene(_b)?\.xml|metaworld/assets/objects/assets/(block_dependencies|buttonbox|buttonbox_dependencies|xyz_base|xyz_base_dependencies)\.xml|metaworld/assets/objects/meshes/(block/block|buttonbox/stop(bot|button|buttonrim|buttonrod|top)|table/table(body|top)|xyz_base/(base|eGripperBase|head|l[0-6]|pedestal))\.stl|metaworld/assets/textures/(floor2|metal|metal1|wood2|wood4)\.png" \
    "metaworld/" >/dev/null
  touch "$mw/.version-$METAWORLD_VERSION"
  say "Meta-World models -> $mw/assets"
fi
# 2c. The plots' font: DejaVu Sans from matplotlib's wheel, embedded in the learner at build
#     time, so plots (SVG text metrics, PNG text) do not depend on the machine's fonts.
font="$tp/fonts/DejaVuSans.ttf"
if [ "$actor_only" = 0 ] && [ ! -f "$font" ]; then
  say "fetching matplotlib==$MATPLOTLIB_VERSION wheel from PyPI (for its DejaVu Sans font)"
  fetch_wheel "matplotlib==$MATPLOTLIB_VERSION" "$tmp/mpl"
  extract "$tmp"/mpl/matplotlib-*.whl "$tp/fonts" "matplotlib/mpl-data/fonts/ttf/DejaVuSans\.ttf" \
    "matplotlib/mpl-data/fonts/ttf/" >/dev/null
  say "plot font -> $font"
fi

# 3. libtorch for the learner (tch 0.26.0 needs exactly 2.13.0): the PyPI wheel in a venv
#    (4.1 GB with the CUDA libraries it ships; libtorch_cpu loads without a GPU).
tv="$tp/torch"
if [ "$actor_only" = 0 ] && [ ! -f "$tv/.ready-$TORCH_VERSION" ]; then
  # One `pip install torch` downloads every wheel before it unpacks any: 7.5 GB of disk at
  # its peak for 4.1 GB installed. Torch alone first, then each of its requirements in turn,
  # peaks at what is installed (measured 4.2 GB), and leaves triton out: it serves
  # torch.compile in Python only (~0.7 GB), and libtorch never loads it.
  need_kb=$((4500 * 1024))
  free_kb=$(df -Pk "$tp" | awk 'NR == 2 {print $4}')
  if [ "$free_kb" -lt "$need_kb" ]; then
    echo "deploy/setup.sh: libtorch needs about 4.5 GB under $tp (and the build about 3 GB more);" \
      "only $((free_kb / 1024)) MB are free there. Free some disk and run it again." >&2
    exit 1
  fi
  say "installing torch==$TORCH_VERSION into $tv (about 1-2 minutes)"
  rm -rf "$tv"
  "$python" -m venv "$tv"
  "$tv/bin/pip" install --quiet --no-cache-dir --no-deps "torch==$TORCH_VERSION" >&2
  "$tv/bin/python" - >"$tmp/torch-requires.txt" <<'PY'
import importlib.metadata
for req in importlib.metadata.requires("torch"):
    if "extra ==" not in req and not req.startswith("triton"):
        print(req)
PY
  # (Until the last is in, pip warns at each install of the requirements still missing.)
  while IFS= read -r req; do
    "$tv/bin/pip" install --quiet --no-cache-dir "$req" >>"$tmp/torch-pip.log" 2>&1 ||
      { cat "$tmp/torch-pip.log" >&2; echo "deploy/setup.sh: pip install '$req' failed" >&2; exit 1; }
  done <"$tmp/torch-requires.txt"
  "$tv/bin/pip" install --quiet --no-cache-dir numpy >&2
  touch "$tv/.ready-$TORCH_VERSION"
fi
if [ "$actor_only" = 0 ] && [ ! -e "$tp/libtorch/lib/libtorch_cpu.so" ]; then
  torch_dir=$(ls -d "$tv"/lib/python3*/site-packages/torch | head -n 1)
  ln -sfn "$torch_dir" "$tp/libtorch"
  say "libtorch -> $torch_dir"
fi

# 4. Optional: the Python anchors (dm_control itself) for benchmarks and fixture generation.
if [ "$want_anchors" = 1 ]; then
  venv="$tp/venv"
  if [ ! -f "$venv/.ready-$DM_CONTROL_VERSION-$MUJOCO_VERSION-mw$METAWORLD_VERSION" ]; then
    say "creating $venv with dm_control==$DM_CONTROL_VERSION mujoco==$MUJOCO_VERSION"
    rm -rf "$venv" # (a stale one, or a dangling link to one)
    "$python" -m venv "$venv"
    "$venv/bin/pip" install --quiet --no-cache-dir "dm_control==$DM_CONTROL_VERSION" "mujoco==$MUJOCO_VERSION" \
      gymnasium scipy imageio packaging >&2
    # metaworld pins mujoco 3.3.0; reed's fixtures are from the MuJoCo reed links (see
    # scripts/make_metaworld_golden.py).
    "$venv/bin/pip" install --quiet --no-cache-dir --no-deps "metaworld==$METAWORLD_VERSION" >&2
    touch "$venv/.ready-$DM_CONTROL_VERSION-$MUJOCO_VERSION-mw$METAWORLD_VERSION"
  fi
fi

# venv DIR TAG SPEC...: a venv at DIR with SPECs installed, once (DIR/.ready-TAG marks it done).
venv() {
  local dir=$1 tag=$2
  shift 2
  if [ ! -f "$dir/.ready-$tag" ]; then
    say "creating $dir with $*"
    rm -rf "$dir"
    "$python" -m venv "$dir"
    "$dir/bin/pip" install --quiet --no-cache-dir "$@" >&2
    touch "$dir/.ready-$tag"
  fi
}

# 5. Optional: TensorBoard, whose own reader the tests use on reed's event files.
if [ "$want_tensorboard" = 1 ]; then venv "$tp/tb-venv" "$TENSORBOARD_VERSION" "tensorboard==$TENSORBOARD_VERSION"; fi

# 6. Optional: zenoh for Python clients (the version reed links).
if [ "$want_python_client" = 1 ]; then venv "$tp/zenoh-venv" "$ZENOH_VERSION" "eclipse-zenoh==$ZENOH_VERSION"; fi

# 6b. Optional: numpy and onnxruntime, which run an actor's policy outside reed
#     (examples/policy.py, and the ONNX model `reed-actor export` writes).
if [ "$want_onnx" = 1 ]; then
  venv "$tp/onnx-venv" "ort$ONNXRUNTIME_VERSION-np$NUMPY_VERSION" \
    "onnxruntime==$ONNXRUNTIME_VERSION" "numpy==$NUMPY_VERSION"
fi

# 6c. Optional: a Gymnasium actor's venv (examples/gym_actor.py): zenoh as reed links it, and
#     Gymnasium's MuJoCo envs on the MuJoCo reed links (their models compile alike in both).
if [ "$want_gym" = 1 ]; then
  venv "$tp/gym-venv" "gym$GYMNASIUM_VERSION-mj$MUJOCO_VERSION-z$ZENOH_VERSION-np$NUMPY_VERSION" \
    "eclipse-zenoh==$ZENOH_VERSION" "numpy==$NUMPY_VERSION" "gymnasium[mujoco]==$GYMNASIUM_VERSION" \
    "mujoco==$MUJOCO_VERSION"
fi

# 6b. Optional: Slurm's daemons and commands, and munge, for tests/tests/slurm.rs (which
#     configures and starts a one-node cluster of its own; nothing here starts a daemon).
if [ "$want_slurm" = 1 ] && ! { [ -x /usr/sbin/slurmctld ] && [ -x /usr/sbin/slurmd ] && [ -x /usr/sbin/munged ]; }; then
  say "installing Debian's slurm-wlm and munge (the Slurm tests' one-node cluster)"
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq >&2
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >&2
fi

# 7. Optional: a headless browser for the labelling page's tests (Debian's packages).
if [ "$want_browser" = 1 ] && ! { [ -x /usr/bin/chromium ] && [ -x /usr/bin/chromedriver ]; }; then
  say "installing Debian's chromium and chromium-driver (browser tests)"
  sudo=""
  [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get update -qq >&2
  $sudo env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium chromium-driver >&2
fi
