#!/usr/bin/env bash
# The serving-speed benchmarks of docs/BENCHMARKS.md in one run, the peer
# beside ours: model_benchmark's forward table (LibTorch, packed fp32, packed
# bf16 on one model, with the machine's matmul peak and triad bandwidth), the
# same-network PyTorch peer (tests/benchmarks/python_peer.py), then the
# forward table again, so drift of a shared machine shows as a difference
# between the two passes. Benchmarks, not tests: nothing here asserts a time.
#
#   bash tests/benchmarks/run_benchmarks.sh [BUILD_DIR] [SECONDS]
# Needs a build (scripts/build.sh) and, for the peer, Debian's python3-torch
# (scripts/install-deps.sh --benchmark-peer).
set -euo pipefail
build=${1:-build}
seconds=${2:-2}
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
