#!/usr/bin/env bash
# The installed client package: `cmake --install` into a temporary prefix,
# build client/example against it with find_package(reds_client), build a
# one-file program with pkg-config, and run both against a real server.
# Usage: client_package_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=$(cd "${1:?usage: client_package_test.sh BUILD_DIR}" && pwd)
OUT=$(mktemp -d)
SERVER_PID=""
trap '[ -n "$SERVER_PID" ] && kill $SERVER_PID 2>/dev/null; rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

cmake --install "$BUILD_DIR" --prefix "$OUT/prefix" > "$OUT/install.log" 2>&1 \
  || { cat "$OUT/install.log"; fail "cmake --install"; }
[ -f "$OUT/prefix/include/reds/client.h" ] || fail "reds/client.h not installed"
[ -f "$OUT/prefix/lib/cmake/reds_client/reds_clientConfig.cmake" ] || fail "no CMake package"
[ -x "$OUT/prefix/bin/reds-client" ] || fail "reds-client not installed"
# One installed stream stack: reds/client.h; the proto-level lifecycle client
# and its channel helpers beside it, not the project's own RewardClient.
[ -f "$OUT/prefix/include/reds_client/client/lifecycle_client.h" ] || fail "lifecycle_client.h not installed"
[ -f "$OUT/prefix/include/reds_client/client/channel.h" ] || fail "channel.h not installed"
[ ! -e "$OUT/prefix/include/reds_client/client/reward_client.h" ] || fail "reward_client.h is installed"

# A sanitizer build's library needs its runtime in the programs linking it.
SAN_FLAGS=""
[ -n "${REDS_SANITIZER_BUILD:-}" ] && SAN_FLAGS="-fsanitize=$REDS_SANITIZER_BUILD"

# find_package(reds_client) -> reds::client
cmake -S client/example -B "$OUT/example" -G Ninja -DCMAKE_PREFIX_PATH="$OUT/prefix" \
  -DCMAKE_CXX_FLAGS="$SAN_FLAGS" \
  > "$OUT/example.log" 2>&1 || { cat "$OUT/example.log"; fail "configuring the example"; }
cmake --build "$OUT/example" >> "$OUT/example.log" 2>&1 || { cat "$OUT/example.log"; fail "building the example"; }

# pkg-config: the same program by hand.
PKG_CONFIG_PATH="$OUT/prefix/lib/pkgconfig" pkg-config --exists reds_client || fail "pkg-config finds no reds_client"
# shellcheck disable=SC2046
g++ -std=c++17 $SAN_FLAGS client/example/main.cc -o "$OUT/reward_loop_pc" \
  $(PKG_CONFIG_PATH="$OUT/prefix/lib/pkgconfig" pkg-config --cflags --libs reds_client) \
  > "$OUT/pc.log" 2>&1 || { cat "$OUT/pc.log"; fail "building with pkg-config"; }

# A server with a one-step model of the synthetic task.
"$BUILD_DIR/model/reds" synth --out "$OUT/data" --episodes 2 > "$OUT/train.log" 2>&1
"$BUILD_DIR/model/reds" train --data "$OUT/data" --out "$OUT/models/synth/1" --preset quick \
  --steps 1 >> "$OUT/train.log" 2>&1 || { cat "$OUT/train.log"; fail "training the test model"; }
PORT=$((20000 + RANDOM % 20000))
"$BUILD_DIR/server/reds-server" --repository "$OUT/models" --address "127.0.0.1:$PORT" \
  --metrics_address "" --data_root "$OUT/server-data" > "$OUT/server.log" 2>&1 &
SERVER_PID=$!
for _ in $(seq 1 100); do
  "$OUT/prefix/bin/reds-client" health --server "127.0.0.1:$PORT" > /dev/null 2>&1 && break
  sleep 0.2
done
"$OUT/prefix/bin/reds-client" health --server "127.0.0.1:$PORT" | grep -q SERVING || fail "server not healthy"
for program in "$OUT/example/reward_loop" "$OUT/reward_loop_pc"; do
  "$program" "127.0.0.1:$PORT" synth > "$OUT/run.log" 2>&1 || { cat "$OUT/run.log"; fail "$program"; }
  [ "$(grep -c '^step ' "$OUT/run.log")" = 20 ] || { cat "$OUT/run.log"; fail "$program: expected 20 steps"; }
done
"$OUT/example/list_jobs" "127.0.0.1:$PORT" > "$OUT/jobs.log" 2>&1 || { cat "$OUT/jobs.log"; fail "list_jobs"; }
grep -q "^0 jobs" "$OUT/jobs.log" || { cat "$OUT/jobs.log"; fail "list_jobs: expected 0 jobs"; }
echo "PASS"
