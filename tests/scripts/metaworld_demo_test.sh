#!/usr/bin/env bash
# The main job on Meta-World (scripts/metaworld_demo.sh) in its reduced mode:
# it must go through the service (upload, Train RPC, live episodes from the
# Python client) and leave the report, the evaluation table, the plots, the
# videos and one CSV row per live step, each live episode the held-out one
# of its seed; a second run must reuse the trained model. Exits 77 (skipped)
# without the Meta-World extra (.venv-metaworld). Usage:
# metaworld_demo_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: metaworld_demo_test.sh BUILD_DIR}
if [ ! -x .venv-metaworld/bin/python ]; then
  echo "SKIP: no .venv-metaworld (scripts/install-deps.sh --metaworld makes it)"
  exit 77
fi
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }
run() {
  SKIP_INSTALL=1 SKIP_BUILD=1 BUILD_DIR=$BUILD_DIR OUT=$OUT/demo PORT=$((20000 + RANDOM % 20000)) \
    bash scripts/metaworld_demo.sh --reduced > "$OUT/log$1" 2>&1 || { tail -n 60 "$OUT/log$1"; fail "metaworld_demo.sh failed (run $1)"; }
}
run 1
grep -q "SUCCEEDED: published model mw-push version 1" "$OUT/log1" || fail "no model published by the Train job"
grep -q "^| expert |" "$OUT/demo/report.md" || fail "report.md has no evaluation table"
grep -q "control loop: send -> reply p50" "$OUT/demo/report.md" || fail "report.md has no live episode"
side=$OUT/demo/test/metaworld_episodes.jsonl
for kind in expert suboptimal; do
  csv=$OUT/demo/live/$kind/steps.csv
  [ "$(wc -l < "$csv")" = 52 ] || fail "$kind: expected 51 CSV rows + header"
  [ "$(stat -c %s "$OUT/demo/live/$kind/reward.png")" -gt 10000 ] || fail "$kind: reward plot missing or blank"
  [ -s "$OUT/demo/live/$kind/episode.mp4" ] || fail "$kind: no video"
  # The live episode is the held-out one of its seed: the same labels, frame by frame.
  seed=$(grep -o 'policy, seed [0-9]*' "$OUT/demo/live_$kind.txt" | head -n 1 | grep -o '[0-9]*$')
  id=$(jq -r "select(.policy == \"$kind\" and .seed == $seed) | .id" "$side" | head -n 1)
  [ -n "$id" ] || fail "$kind: no held-out episode of seed $seed"
  [ "$(cut -d, -f6 "$csv" | tail -n +2 | paste -sd,)" = "$(jq -r '.labels | map(tostring) | join(",")' "$OUT/demo/test/$id/episode.json")" ] ||
    fail "$kind: the live labels are not those of the held-out episode $id"
done
run 2
grep -q "training: reused" "$OUT/log2" || fail "the second run trained again"
grep -q "^| expert |" "$OUT/demo/report.md" || fail "second run: no evaluation table"
echo "PASS"
