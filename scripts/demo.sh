#!/usr/bin/env bash
# The main job, end to end on the embedded default (a conv encoder trained
# from scratch, hashed-text subtask embeddings):
#   1. install dependencies and build;
#   2. make demonstration data in the MuJoCo task suite (drawer_open: grab the
#      handle, pull the drawer to the target, hold it), expert and suboptimal;
#   3. train a REDS model (progress, losses, ETA are printed);
#   4. evaluate it on held-out expert and suboptimal episodes (EPIC distance,
#      subtask precision) and plot the reward of one episode of each;
#   5. serve it with reds-server and stream a held-out episode through
#      reds-client, step by step.
#
# Environment knobs: OUT (default demo-out), TASK (default drawer_open),
# STEPS (training steps, default 3000: ~7 minutes on 2 cores), SKIP_INSTALL=1,
# SKIP_BUILD=1.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-demo-out}
TASK=${TASK:-drawer_open}
STEPS=${STEPS:-3000}
[ "${SKIP_INSTALL:-0}" = 1 ] || bash scripts/install-deps.sh
[ "${SKIP_BUILD:-0}" = 1 ] || bash scripts/build.sh
BIN=build
REDS=$BIN/model/reds
SIM=$BIN/sim/reds-sim

rm -rf "$OUT"
mkdir -p "$OUT"
echo "== 1/5 demonstration data: $TASK"
$SIM generate --task "$TASK" --episodes 30 --policy expert --seed 1 --out "$OUT/train" 2>/dev/null
$SIM generate --task "$TASK" --episodes 10 --policy suboptimal --seed 1000 --out "$OUT/train" 2>/dev/null
$SIM generate --task "$TASK" --episodes 6 --policy expert --seed 5000 --out "$OUT/test" 2>/dev/null
$SIM generate --task "$TASK" --episodes 6 --policy suboptimal --seed 6000 --out "$OUT/test" 2>/dev/null
$SIM render --task "$TASK" --seed 5000 --video "$OUT/episode.mp4" --sheet "$OUT/episode.png" 2>/dev/null

echo "== 2/5 training ($STEPS steps, quick preset, front camera)"
$REDS train --data "$OUT/train" --out "$OUT/models/$TASK/1" --preset quick --steps "$STEPS" \
  --cameras front --log_every 25

echo "== 3/5 evaluation on held-out episodes"
$REDS eval --model "$OUT/models/$TASK/1" --data "$OUT/test" | tee "$OUT/eval.txt"
echo "-- with the monotonic subtask cursor"
$REDS eval --model "$OUT/models/$TASK/1" --data "$OUT/test" --monotonic | tee -a "$OUT/eval.txt"

echo "== 4/5 reward plots"
$REDS score --model "$OUT/models/$TASK/1" --episode "$OUT/test/ep_000000" \
  --csv "$OUT/expert.csv" --plot "$OUT/expert.png"
$REDS score --model "$OUT/models/$TASK/1" --episode "$OUT/test/ep_000006" \
  --csv "$OUT/suboptimal.csv" --plot "$OUT/suboptimal.png"

echo "== 5/5 serving: reds-server on $OUT/models, one episode streamed by reds-client"
PORT=${PORT:-50151}
$BIN/server/reds-server --repository "$OUT/models" --address "127.0.0.1:$PORT" \
  --metrics_address "" > "$OUT/server.log" 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do
  $BIN/client/reds-client list --server "127.0.0.1:$PORT" 2>/dev/null | grep -q READY && break
  sleep 0.3
done
$BIN/client/reds-client list --server "127.0.0.1:$PORT"
$BIN/client/reds-client score --server "127.0.0.1:$PORT" --model "$TASK" \
  --episode "$OUT/test/ep_000000" --csv "$OUT/streamed.csv"
kill -TERM $SERVER_PID
wait $SERVER_PID 2>/dev/null || true
trap - EXIT
echo "done: $OUT/eval.txt, $OUT/expert.png, $OUT/suboptimal.png, $OUT/episode.mp4, $OUT/streamed.csv"
