#!/usr/bin/env bash
# The README's main job (scripts/demo.sh) in its reduced mode: it must go
# through the service (upload, Train RPC, live episodes) and leave the report,
# the evaluation table, the plots, the videos and one CSV row per live step;
# a second run must reuse the trained model. Usage: demo_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: demo_test.sh BUILD_DIR}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }
run() {
  SKIP_INSTALL=1 SKIP_BUILD=1 BUILD_DIR=$BUILD_DIR OUT=$OUT/demo PORT=$((20000 + RANDOM % 20000)) \
    bash scripts/demo.sh --reduced > "$OUT/log$1" 2>&1 || { tail -n 60 "$OUT/log$1"; fail "demo.sh failed (run $1)"; }
}
run 1
grep -q "SUCCEEDED: published model drawer_open version 1" "$OUT/log1" || fail "no model published by the Train job"
grep -q "^| expert |" "$OUT/demo/report.md" || fail "report.md has no evaluation table"
grep -q "control loop: send -> reply p50" "$OUT/demo/report.md" || fail "report.md has no live episode"
for kind in expert suboptimal; do
  [ "$(wc -l < "$OUT/demo/live/$kind/steps.csv")" = 32 ] || fail "$kind: expected 31 CSV rows + header"
  [ "$(stat -c %s "$OUT/demo/live/$kind/reward.png")" -gt 10000 ] || fail "$kind: reward plot missing or blank"
  [ -s "$OUT/demo/live/$kind/episode.mp4" ] || fail "$kind: no video"
done
run 2
grep -q "training: reused" "$OUT/log2" || fail "the second run trained again"
grep -q "^| expert |" "$OUT/demo/report.md" || fail "second run: no evaluation table"
echo "PASS"
