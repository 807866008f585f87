#!/usr/bin/env bash
# Installs every Debian package the project needs to build, test and run, on a
# minimal Debian 12 (checked in a pristine container by
# scripts/check-fresh-machine.sh, which CI runs). Idempotent: packages already
# present are skipped. This is the one place that lists the project's system
# dependencies.
#   scripts/install-deps.sh                    # build, test, run
#   scripts/install-deps.sh --container-tools  # only Podman and debootstrap (fresh-machine check, images)
#   scripts/install-deps.sh --benchmark-peer   # only PyTorch for the benchmarks' Python peer
#   scripts/install-deps.sh --fuzz             # only clang and libFuzzer (scripts/fuzz.sh)
#   scripts/install-deps.sh --metaworld        # only the Meta-World extra: Debian's python3,
#                                              # venv and Mesa, then .venv-metaworld from PyPI
#                                              # (client/python/metaworld/requirements.txt)
#   scripts/install-deps.sh --minilm           # only Debian's PyTorch 1.13 and venv, to export
#                                              # the MiniLM text tower (scripts/export_minilm.sh)
set -euo pipefail
proj=$(cd "$(dirname "$0")/.." && pwd)

PACKAGES=(
  # Toolchain
  build-essential cmake ninja-build ccache pkg-config git
  # Experiment runner (scripts/experiment.sh: JSON to markdown)
  jq
  # Neural networks (LibTorch CPU) and a fast BLAS for it
  libtorch-dev libopenblas0-openmp
  # RPC
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev grpc-proto
  # Math, images, logging, JSON, HTTP (metrics), checksums
  libeigen3-dev libopencv-dev libgoogle-glog-dev libgflags-dev
  nlohmann-json3-dev libcpp-httplib-dev libssl-dev
  # CLIP's tokenizer: Unicode categories (ICU) and gzip'd merges files (zlib)
  libicu-dev zlib1g-dev
  # Tests and benchmarks (openssl: the TLS tests make their certificates)
  libgtest-dev libgmock-dev libbenchmark-dev openssl
  # Simulation and headless rendering
  # (libopengl-dev: libOpenGL.so, which CMake's FindOpenGL requires even for EGL)
  libmujoco-dev libqhull-dev libosmesa6-dev libegl-dev libopengl-dev libegl-mesa0 libgl1-mesa-dri
  # Python client (client/python, for /usr/bin/python3; OpenCV reads PNGs in its example)
  python3-grpcio python3-protobuf python3-numpy python3-opencv
)
# Rootful Podman with runc, and debootstrap to make base images offline.
CONTAINER_TOOLS=(podman buildah runc debootstrap podman-compose golang-github-containernetworking-plugin-dnsname)

# The same-network PyTorch scorer the benchmarks run beside ours
# (tests/benchmarks/python_peer.py); not needed to build, test or serve.
BENCHMARK_PEER=(python3-torch)

# clang with libFuzzer and its sanitizer runtimes (scripts/fuzz.sh).
FUZZ=(clang-14 libclang-rt-14-dev clang)

# The Meta-World dataset writer (client/python/metaworld, docs/METAWORLD.md):
# Debian's Python 3.11 with venv (the virtual environment gets its pinned
# packages from PyPI), Mesa for headless rendering (EGL; OSMesa as the
# fallback), certificates for pip. Not needed to build, test or serve.
METAWORLD=(python3 python3-venv ca-certificates libegl1 libegl-mesa0 libgl1-mesa-dri libgl1
           libopengl0 libosmesa6)
# Exporting the pre-trained MiniLM text tower (scripts/export_minilm.sh): a
# torch whose TorchScript files LibTorch 1.13 reads, venv and certificates
# for pip. Not needed to build, test or serve.
MINILM=(python3-torch python3-numpy python3-venv ca-certificates)
METAWORLD_VENV=$proj/.venv-metaworld
METAWORLD_REQUIREMENTS=$proj/client/python/metaworld/requirements.txt

extra=""
case "${1:-}" in
  "") ;;
  --container-tools) PACKAGES=("${CONTAINER_TOOLS[@]}") ;;
  --benchmark-peer) PACKAGES=("${BENCHMARK_PEER[@]}") ;;
  --fuzz) PACKAGES=("${FUZZ[@]}") ;;
  --metaworld) PACKAGES=("${METAWORLD[@]}"); extra=metaworld ;;
  --minilm) PACKAGES=("${MINILM[@]}") ;;
  *) echo "usage: install-deps.sh [--container-tools | --benchmark-peer | --fuzz | --metaworld | --minilm]" >&2
     exit 2 ;;
esac

SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#PACKAGES[@]} packages present"
else
  echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
  echo "install-deps: done"
fi
[ "$extra" = metaworld ] || exit 0

# The Meta-World virtual environment: Debian's python3 (not a pyenv or conda
# one on PATH), the pinned requirements (pip's own configuration applies:
# /etc/pip.conf, PIP_* variables), the project's Python packages on its path
# (a .pth file: reds_client for the dataset writer, reds_metaworld), then one
# rendered frame as a check. Idempotent: an existing environment is brought to
# the pins.
py=/usr/bin/python3
if [ ! -x "$METAWORLD_VENV/bin/python" ]; then
  echo "install-deps: making $METAWORLD_VENV ($($py --version))"
  $py -m venv "$METAWORLD_VENV"
fi
"$METAWORLD_VENV/bin/python" -m pip install --no-input -q -r "$METAWORLD_REQUIREMENTS"
"$METAWORLD_VENV/bin/python" -m pip check
site=$("$METAWORLD_VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
printf '%s\n' "$proj/client/python" "$proj/client/python/metaworld" > "$site/reds-project.pth"
MUJOCO_GL=${MUJOCO_GL:-egl} "$METAWORLD_VENV/bin/python" - <<'PY'
import importlib.metadata as md
from reds_metaworld import runner
env = runner.MetaWorldEnv("push", size=16)
env.reset(0)
frame = env.render()["corner"]
env.close()
assert frame.shape == (16, 16, 3) and frame.std() > 0, "rendered an empty frame"
import cv2, grpc, google.protobuf  # the live client's (reds_metaworld live)
print("install-deps: Meta-World ready: .venv-metaworld (metaworld %s, mujoco %s, gymnasium %s, "
      "grpcio %s, opencv %s), headless rendering works"
      % (md.version("metaworld"), md.version("mujoco"), md.version("gymnasium"),
         grpc.__version__, cv2.__version__))
PY
