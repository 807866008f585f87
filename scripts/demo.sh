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
# STEPS (training steps, default 3000: ~14 minutes on 2 cores with two
# cameras), CAMERAS (default front,wrist), SKIP_INSTALL=1, SKIP_BUILD=1.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-demo-out}
TASK=${TASK:-drawer_open}
STEPS=${STEPS:-3000}
# Phase timings, printed with the outputs at the end.
PHASES=()
phase_start=$(date +%s)
job_start=$phase_start
phase_done() {  # phase_done NAME: records the time since the previous phase ended
  local now; now=$(date +%s)
  PHASES+=("$(printf '%-34s %5d s' "$1" $((now - phase_start)))")
  phase_start=$now
}
if [ "${SKIP_INSTALL:-0}" != 1 ]; then bash scripts/install-deps.sh; phase_done "install dependencies"; fi
if [ "${SKIP_BUILD:-0}" != 1 ]; then bash scripts/build.sh; phase_done "build"; fi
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
phase_done "1 demonstration data (sim)"

# Cameras: front and wrist (CAMERAS=front for one), the set chosen on
# validation seeds (docs/RESULTS.md, "Cameras").
CAMERAS=${CAMERAS:-front,wrist}
echo "== 2/5 training ($STEPS steps, quick preset, cameras $CAMERAS)"
$REDS train --data "$OUT/train" --out "$OUT/models/$TASK/1" --preset quick --steps "$STEPS" \
  --cameras "$CAMERAS" --log_every 25
phase_done "2 training"

echo "== 3/5 evaluation on held-out episodes"
$REDS eval --model "$OUT/models/$TASK/1" --data "$OUT/test" | tee "$OUT/eval.txt"
echo "-- with the monotonic subtask cursor"
$REDS eval --model "$OUT/models/$TASK/1" --data "$OUT/test" --monotonic | tee -a "$OUT/eval.txt"
phase_done "3 evaluation"

echo "== 4/5 reward plots"
$REDS score --model "$OUT/models/$TASK/1" --episode "$OUT/test/ep_000000" \
  --csv "$OUT/expert.csv" --plot "$OUT/expert.png"
$REDS score --model "$OUT/models/$TASK/1" --episode "$OUT/test/ep_000006" \
  --csv "$OUT/suboptimal.csv" --plot "$OUT/suboptimal.png"
phase_done "4 reward plots"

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
phase_done "5 serving"

echo
echo "== done in $(( $(date +%s) - job_start )) s"
printf '  %s\n' "${PHASES[@]}"
echo "outputs:"
echo "  evaluation table     $OUT/eval.txt"
echo "  reward plots (PNG)   $OUT/expert.png $OUT/suboptimal.png"
echo "  episode video, sheet $OUT/episode.mp4 $OUT/episode.png"
echo "  rewards (CSV)        $OUT/expert.csv $OUT/suboptimal.csv $OUT/streamed.csv (served)"
echo "  model                $OUT/models/$TASK/1"
echo "  server log           $OUT/server.log"
