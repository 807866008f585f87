#!/usr/bin/env bash
# The serving-speed benchmarks of docs/BENCHMARKS.md in one run, the peer
# beside ours: model_benchmark's forward table (LibTorch, packed fp32, packed
# bf16 on one model, with the machine's matmul peak and triad bandwidth), the
# same-network PyTorch peer (tests/benchmarks/python_peer.py), then the
# forward table again, so drift of a shared machine shows as a difference
# between the two passes. Benchmarks, not tests: nothing here asserts a time.
#
#   bash tests/benchmarks/run_benchmarks.sh [BUILD_DIR] [SECONDS]
#   bash tests/benchmarks/run_benchmarks.sh BUILD_DIR STEPS train [THREADS] [DATA]
# The second form is the training-throughput run instead: train_benchmark
# (the main job's training step in fp32 and bf16, STEPS steps per row), the
# peer's same step in fp32 and bf16, train_benchmark again; THREADS [2],
# DATA a dataset folder [synthetic two-camera data].
# Needs a build (scripts/build.sh) and, for the peer, Debian's python3-torch
# (scripts/install-deps.sh --benchmark-peer).
set -euo pipefail
build=${1:-build}
seconds=${2:-2}
if [[ ${3:-} == train ]]; then
  threads=${4:-2}
  data=()
  [[ -n ${5:-} ]] && data=(--data "$5")
  train="$build/tests/benchmarks/train_benchmark"
  [[ -x $train ]] || { echo "no $train: run scripts/build.sh first" >&2; exit 1; }
  echo "## $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
  echo
  echo "### ours, pass 1"
  OMP_NUM_THREADS=$threads "$train" --threads "$threads" --steps "$seconds" --passes 1 "${data[@]}" 2>/dev/null
  echo
  if /usr/bin/python3 -c 'import torch' 2>/dev/null; then
    echo "### the PyTorch peer"
    OMP_NUM_THREADS=$threads /usr/bin/python3 "$(dirname "$0")/python_peer.py" --threads "$threads" \
      --main_job_training "$seconds"
    echo
  else
    echo "(no python3-torch: the peer is skipped; scripts/install-deps.sh --benchmark-peer)"
  fi
  echo "### ours, pass 2"
  OMP_NUM_THREADS=$threads "$train" --threads "$threads" --steps "$seconds" --passes 1 "${data[@]}" 2>/dev/null
  exit 0
fi
bench="$build/tests/benchmarks/model_benchmark"
[[ -x $bench ]] || { echo "no $bench: run scripts/build.sh first" >&2; exit 1; }
echo "## $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"
echo
echo "### ours, pass 1"
OMP_NUM_THREADS=2 "$bench" --threads 2 --seconds "$seconds" --forwards_only 1
if /usr/bin/python3 -c 'import torch' 2>/dev/null; then
  echo "### the PyTorch peer"
  OMP_NUM_THREADS=2 /usr/bin/python3 "$(dirname "$0")/python_peer.py" --threads 2 --seconds "$seconds"
  echo
else
  echo "(no python3-torch: the peer is skipped; scripts/install-deps.sh --benchmark-peer)"
fi
echo "### ours, pass 2"
OMP_NUM_THREADS=2 "$bench" --threads 2 --seconds "$seconds" --forwards_only 1
