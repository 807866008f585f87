#!/usr/bin/env bash
# scripts/lifecycle.sh in its reduced mode must finish (it checks that the
# killed job continued from its checkpoint, and the absence of a partial
# version, itself) and leave the expected
# state: two versions, stable = 1 after the rollback, an audit log of the
# four rollout changes. Usage: lifecycle_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: lifecycle_test.sh BUILD_DIR}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }
BUILD_DIR=$BUILD_DIR bash scripts/lifecycle.sh --reduced --out "$OUT/run" > "$OUT/log" 2>&1 \
  || { tail -n 60 "$OUT/log"; tail -n 30 "$OUT/run/server.log" 2>/dev/null; fail "lifecycle.sh failed"; }
grep -q "SUCCEEDED: published model push version 1" "$OUT/log" || fail "M0 was not published"
grep -q "SUCCEEDED: published model push version 2" "$OUT/log" || fail "M1 was not published"
grep -q "wrote dataset rollouts_m0" "$OUT/log" || fail "the relabelled dataset was not written"
grep -q "continues from its checkpoint at step [1-9]" "$OUT/log" || fail "the killed job did not continue from a checkpoint"
grep -q "canary split: 10.0% of new sessions" "$OUT/log" || fail "no canary split"
[ "$(jq -r .stable "$OUT/run/models/push/labels.json")" = 1 ] || fail "stable is not 1 after the rollback"
[ "$(wc -l < "$OUT/run/models/push/audit.log")" = 4 ] || fail "audit log: $(cat "$OUT/run/models/push/audit.log")"
[ -d "$OUT/run/models/push/2" ] && [ ! -e "$OUT/run/models/push/3" ] || fail "versions on disk: $(ls "$OUT/run/models/push")"
if grep -q "$(cat "$OUT/run/admin.token")" "$OUT/run/server.log"; then fail "the token appears in the server log"; fi
echo "PASS"
