#!/usr/bin/env bash
# Configures and builds the project into build/ (Ninja, ccache when present).
# Usage: scripts/build.sh [extra cmake -D options]
# Environment: BUILD_DIR, JOBS, BUILD_TYPE, BUILD_TARGETS (ninja targets to
# build; default: all).
set -euo pipefail
cd "$(dirname "$0")/.."
BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-$(nproc)}
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=${BUILD_TYPE:-RelWithDebInfo} "$@" >/dev/null
# shellcheck disable=SC2086  # BUILD_TARGETS is a list of target names
ninja -C "$BUILD_DIR" -j "$JOBS" ${BUILD_TARGETS:-}
