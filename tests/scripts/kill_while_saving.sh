#!/usr/bin/env bash
# SIGKILL of `reds train` at random points of its run and of the save of a
# new model version, repeated: after every kill each version folder in the repository
# is either absent or complete (it loads and scores an episode), version 1
# is byte for byte what it was, and the only other entries are hidden
# staging folders (".staging-", ignored by the server). Not a unit test: its
# result is recorded in docs/RELIABILITY.md.
#
# Usage: tests/scripts/kill_while_saving.sh BUILD_DIR [REPEATS (default 50)]
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=$(cd "${1:?usage: kill_while_saving.sh BUILD_DIR [REPEATS]}" && pwd)
REPEATS=${2:-50}
REDS=$BUILD_DIR/model/reds
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

"$REDS" synth --out "$OUT/data" --episodes 2 > "$OUT/synth.log" 2>&1 || { cat "$OUT/synth.log"; fail "synth"; }
EPISODE=$(find "$OUT/data" -maxdepth 1 -name 'ep_*' | sort | head -n 1)
train() {  # train OUT_DIR (exec: the background job's pid is reds itself, so kill -9 hits it)
  OMP_NUM_THREADS=2 exec "$REDS" train --data "$OUT/data" --out "$1" --preset quick --steps 2 --threads 2
}
REPO=$OUT/repo/m
start=$(date +%s%N)
(train "$REPO/1") > "$OUT/train1.log" 2>&1 || { cat "$OUT/train1.log"; fail "training version 1"; }
full_ms=$(( ($(date +%s%N) - start) / 1000000 ))
v1_digest=$(cd "$REPO/1" && find . -type f | sort | xargs sha256sum | sha256sum)
echo "a full run takes $full_ms ms; $REPEATS kills, half at random moments, half during the save"

complete=0 absent=0 staging_left=0 during_save=0
for i in $(seq 1 "$REPEATS"); do
  v=$((i + 1))
  train "$REPO/$v" > "$OUT/train$v.log" 2>&1 &
  pid=$!
  if (( i % 2 )); then
    # Odd runs: at a random moment of the whole run.
    delay_ms=$(( RANDOM % (full_ms + 1) ))
  else
    # Even runs: during the save, a random time after the staging folder
    # appears (the save of the quick preset's weights takes tens of ms).
    while kill -0 "$pid" 2>/dev/null && ! compgen -G "$REPO/$v.staging-*" > /dev/null; do sleep 0.002; done
    delay_ms=$(( RANDOM % 80 ))
    during_save=$((during_save + 1))
  fi
  sleep "$(printf '%d.%03d' $((delay_ms / 1000)) $((delay_ms % 1000)))"
  kill -9 "$pid" 2>/dev/null || true
  wait "$pid" 2>/dev/null || true
  # Every visible version loads and scores; version 1 is untouched.
  for dir in "$REPO"/*; do
    name=$(basename "$dir")
    case $name in
      *.staging-*|*.old-*) staging_left=$((staging_left + 1)); continue ;;
      [0-9]*) ;;
      *) fail "run $i: unexpected entry $name" ;;
    esac
    "$REDS" score --model "$dir" --episode "$EPISODE" --csv "$OUT/score.csv" --threads 2 \
      > "$OUT/score.log" 2>&1 || { cat "$OUT/score.log"; fail "run $i: version $name is visible but does not load"; }
  done
  if [ -d "$REPO/$v" ]; then complete=$((complete + 1)); else absent=$((absent + 1)); fi
  [ "$(cd "$REPO/1" && find . -type f | sort | xargs sha256sum | sha256sum)" = "$v1_digest" ] \
    || fail "run $i: version 1 changed"
  # Clean the hidden leftovers so the next run's check stays small.
  rm -rf "$REPO"/*.staging-* "$REPO"/*.old-*
done
echo "PASS: $REPEATS kills ($during_save aimed at the save): $complete versions complete (killed after the commit), $absent absent" \
     "(killed before it), 0 partial; $staging_left hidden staging folders left behind; version 1 intact"
