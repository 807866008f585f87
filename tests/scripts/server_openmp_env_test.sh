#!/usr/bin/env bash
# reds-server sleeps idle OpenMP workers (model/runtime.h SleepIdleOpenMpWorkers):
# started without OMP_WAIT_POLICY it runs with PASSIVE (it re-executes
# itself, keeping its PID and flags, and serves); a value the operator set
# (ACTIVE, or empty for the runtime's default) is kept as it is.
#
# Usage: server_openmp_env_test.sh BUILD_DIR
set -euo pipefail
BUILD_DIR=$(cd "${1:?usage: server_openmp_env_test.sh BUILD_DIR}" && pwd)
SERVER=$BUILD_DIR/server/reds-server
CLIENT=$BUILD_DIR/client/reds-client
REPO=$(mktemp -d)
PID=""
trap '[ -n "$PID" ] && kill -9 "$PID" 2>/dev/null; rm -rf "$REPO"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

check() {  # check EXPECTED [env assignment]: the server's OMP_WAIT_POLICY
  local expected=$1; shift
  local address=127.0.0.1:$((20000 + RANDOM % 20000))
  env "$@" "$SERVER" --repository "$REPO" --address "$address" --metrics_address "" > "$REPO.log" 2>&1 &
  PID=$!
  for _ in $(seq 1 100); do "$CLIENT" --server "$address" health > /dev/null 2>&1 && break; sleep 0.1; done
  "$CLIENT" --server "$address" health > /dev/null || fail "the server ($*) does not serve: $(cat "$REPO.log")"
  local got
  got=$(tr '\0' '\n' < "/proc/$PID/environ" | grep '^OMP_WAIT_POLICY=' || echo "(unset)")
  [ "$got" = "$expected" ] || fail "with $*: $got, expected $expected"
  kill "$PID"; wait "$PID" 2>/dev/null || true; PID=""
}
check "OMP_WAIT_POLICY=PASSIVE" -u OMP_WAIT_POLICY
check "OMP_WAIT_POLICY=ACTIVE" OMP_WAIT_POLICY=ACTIVE
check "OMP_WAIT_POLICY=" OMP_WAIT_POLICY=
rm -f "$REPO.log"
echo "PASS: unset -> PASSIVE (same PID, serving); ACTIVE and empty kept"
