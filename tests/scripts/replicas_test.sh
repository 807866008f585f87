#!/usr/bin/env bash
# Replicas on one repository (docs/DEPLOY.md): a publishing server (the
# lifecycle services on) and two scoring replicas (--data_root= : lifecycle
# off) serve one repository folder while every replica carries a stream of
# Score sessions. The publisher trains two versions through the Train RPC,
# labels one and runs a canary to promotion; every replica lists each new
# version READY within its poll interval (plus slack) and never a version
# that is not whole; then the publisher is killed (SIGKILL) while it saves a
# third version: no version folder appears, its reservation is all that is
# left, and the replicas keep serving. A second publisher then takes the
# next version number past the dead one's reservation. No stream of any
# replica may fail through all of it.
#
# Usage: replicas_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=$(cd "${1:?usage: replicas_test.sh BUILD_DIR}" && pwd)
REDS=$BUILD_DIR/model/reds
SERVER=$BUILD_DIR/server/reds-server
CLIENT=$BUILD_DIR/client/reds-client
OUT=$(mktemp -d)
PIDS=()
cleanup() {
  touch "$OUT/stop"
  for p in "${PIDS[@]}"; do kill -9 "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$OUT"
}
trap cleanup EXIT
fail() { echo "FAIL: $*"; for f in "$OUT"/*.log; do echo "--- $f"; tail -n 15 "$f"; done; exit 1; }
POLL_S=1
REPO=$OUT/repo
BASE=$((20000 + RANDOM % 20000))
PUB=127.0.0.1:$BASE
REPLICAS=(127.0.0.1:$((BASE + 1)) 127.0.0.1:$((BASE + 2)))

"$REDS" synth --out "$OUT/data" --episodes 4 --size 32 > "$OUT/synth.log" 2>&1 || fail "synth"
EPISODE=$(find "$OUT/data" -maxdepth 1 -name 'ep_*' | sort | head -n 1)
OMP_NUM_THREADS=1 "$REDS" train --data "$OUT/data" --out "$REPO/m/1" --preset quick --steps 2 --threads 1 \
  > "$OUT/train1.log" 2>&1 || fail "training version 1"

serve() {  # serve ADDRESS LOG [flags]: starts a server on the repository
  local address=$1 log=$2; shift 2
  OMP_NUM_THREADS=1 "$SERVER" --repository "$REPO" --address "$address" --metrics_address "" \
    --poll_interval "${POLL_S}s" --version_policy all --score_threads 1 "$@" >> "$OUT/$log" 2>&1 &
  PIDS+=($!)
  LAST_PID=$!
  for _ in $(seq 1 150); do
    "$CLIENT" --server "$address" health > /dev/null 2>&1 && return 0
    sleep 0.2
  done
  fail "the server on $address did not come up"
}
cli() { local address=$1; shift; "$CLIENT" --server "$address" --deadline_ms 60000 "$@"; }
serve "$PUB" publisher.log --data_root "$OUT/pub-data" --train_threads 1
PUB_PID=$LAST_PID
for r in "${REPLICAS[@]}"; do serve "$r" "replica-${r##*:}.log" --data_root=; done

# The load: on each replica, one Score session after another over the
# episode, until the stop file; every failed session is counted.
load() {  # load ADDRESS
  local n=0 bad=0
  while [ ! -f "$OUT/stop" ]; do
    if cli "$1" score --model m --episode "$EPISODE" > "$OUT/score-${1##*:}.out" 2>&1; then
      n=$((n + 1))
    else
      bad=$((bad + 1)); cp "$OUT/score-${1##*:}.out" "$OUT/score-${1##*:}-failed-$bad.out"
    fi
    echo "$n $bad" > "$OUT/load-${1##*:}.count"
  done
}
for r in "${REPLICAS[@]}"; do load "$r" & PIDS+=($!); done

# ready_everywhere VERSION: every replica lists VERSION of m READY within
# the poll interval plus slack; prints the seconds it took.
ready_everywhere() {
  local start; start=$(date +%s%N)
  for r in "${REPLICAS[@]}"; do
    for _ in $(seq 1 $((POLL_S * 10 + 50))); do
      cli "$r" list 2>/dev/null | grep -Eq "^ +version $1 +READY" && continue 2
      sleep 0.1
    done
    fail "replica $r does not list version $1 READY: $(cli "$r" list 2>&1)"
  done
  echo "$(( ($(date +%s%N) - start) / 1000000 ))"
}
# No replica ever listed a version that failed to load (a partial folder).
no_failed_loads() {
  for r in "${REPLICAS[@]}"; do
    ! grep -q "FAILED" <(cli "$r" list 2>&1) || fail "replica $r lists a FAILED version: $(cli "$r" list 2>&1)"
  done
}

cli "$PUB" upload --data "$OUT/data" --dataset d > "$OUT/upload.log" 2>&1 || fail "upload"
for v in 2 3; do
  cli "$PUB" train --model m --datasets d --preset quick --steps 4 > "$OUT/train$v.log" 2>&1 || fail "train $v"
  [ -f "$REPO/m/$v/manifest.json" ] || fail "version $v was not published"
  echo "version $v: READY on both replicas after $(ready_everywhere "$v") ms"
  no_failed_loads
done
cli "$PUB" label --model m --label stable --version 2 > /dev/null || fail "label"
cli "$PUB" canary --model m --version 3 --share 0.5 > /dev/null || fail "canary"
cli "$PUB" promote --model m > /dev/null || fail "promote"
sleep $((POLL_S + 2))
for r in "${REPLICAS[@]}"; do
  cli "$r" list 2>&1 | grep -q "stable" || fail "replica $r does not list the stable label: $(cli "$r" list 2>&1)"
done

# SIGKILL of the publisher while it saves version 4: the save is the moment
# its staging folder appears inside the reservation.
cli "$PUB" train --model m --datasets d --preset quick --steps 6 --no_wait > "$OUT/train4.log" 2>&1 || fail "train 4"
for _ in $(seq 1 3000); do
  compgen -G "$REPO/m/.reserved-4/version.staging-*" > /dev/null && break
  [ -d "$REPO/m/4" ] && break
  sleep 0.01
done
kill -9 "$PUB_PID"
wait "$PUB_PID" 2>/dev/null || true
if [ -d "$REPO/m/4" ]; then
  echo "the save finished before the kill: version 4 is whole"
  ready_everywhere 4 > /dev/null
else
  [ -d "$REPO/m/.reserved-4" ] || fail "no version 4 and no reservation left: the kill came too early"
  sleep $((POLL_S + 2))
  for r in "${REPLICAS[@]}"; do
    if cli "$r" list 2>&1 | grep -Eq "^ +version 4 "; then fail "replica $r lists the killed version 4"; fi
  done
  echo "killed during the save of version 4: no version folder, the reservation left"
fi
no_failed_loads
# A new publisher skips the dead one's reservation.
serve "$PUB" publisher2.log --data_root "$OUT/pub-data" --train_threads 1
cli "$PUB" train --model m --datasets d --preset quick --steps 2 > "$OUT/train5.log" 2>&1 || fail "train after the kill"
[ -f "$REPO/m/5/manifest.json" ] || fail "the next version is not 5: $(ls -a "$REPO/m")"
echo "version 5 (past the reservation): READY on both replicas after $(ready_everywhere 5) ms"
no_failed_loads

touch "$OUT/stop"
sleep 3
for r in "${REPLICAS[@]}"; do
  read -r n bad < "$OUT/load-${r##*:}.count"
  echo "replica $r: $n sessions scored, $bad failed"
  [ "$bad" = 0 ] || { cat "$OUT"/score-"${r##*:}"-failed-*.out | tail -n 20; fail "replica $r: $bad sessions failed"; }
  [ "$n" -ge 3 ] || fail "replica $r scored only $n sessions"
done
echo "PASS"
