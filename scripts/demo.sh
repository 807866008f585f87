#!/usr/bin/env bash
# The main job, end to end on the embedded default (a conv encoder trained
# from scratch, hashed-text subtask embeddings), through the service the way a
# lab uses it:
#   1. install dependencies and build;
#   2. make demonstration data in the MuJoCo task suite (drawer_open: grab the
#      handle, pull the drawer to the target, hold it), expert and suboptimal,
#      and held-out test episodes;
#   3. start reds-server, upload the demonstrations (DatasetService) and train
#      through the Train RPC (JobService), watching its progress (steps,
#      losses, ETA); the server publishes the model as version 1;
#   4. evaluate it on the held-out episodes (EPIC distance, subtask precision);
#   5. run live MuJoCo episodes with reds-mujoco-demo, a held-out expert and a
#      failing suboptimal one, streaming every step's frames to the server:
#      reward plots (PNG), videos (MP4), per-step CSVs, control-loop latency;
#   6. write a short report (report.md).
# A second run reuses the build, the data and the trained model (same
# settings) and only serves, evaluates and runs the live episodes again.
#
# Flags: --reduced (a tiny run for CI: 4 + 2 training episodes, 20 steps,
# short live episodes), --retrain (ignore the cached model).
# Environment knobs: OUT (default demo-out), TASK (default drawer_open),
# STEPS (training steps, default 1200: ~8 minutes on 2 cores with two
# cameras; the part after the build stays within 12 minutes), CAMERAS (default front,wrist), PORT (default 50151),
# SKIP_INSTALL=1, SKIP_BUILD=1, BUILD_DIR (default build).
set -euo pipefail
cd "$(dirname "$0")/.."
REDUCED=0
RETRAIN=0
for arg in "$@"; do
  case "$arg" in
    --reduced) REDUCED=1 ;;
    --retrain) RETRAIN=1 ;;
    -h|--help) sed -n '2,25p' "$0"; exit 0 ;;
    *) echo "demo: unknown flag $arg" >&2; exit 2 ;;
  esac
done
OUT=${OUT:-demo-out}
TASK=${TASK:-drawer_open}
STEPS=${STEPS:-1200}
CAMERAS=${CAMERAS:-front,wrist}
N_EXPERT=30; N_SUBOPT=10; N_TEST=6; LIVE_STEPS=150
if [ "$REDUCED" = 1 ]; then
  N_EXPERT=4; N_SUBOPT=2; N_TEST=2; STEPS=${STEPS_REDUCED:-20}; LIVE_STEPS=30
fi
# Phase timings, printed with the outputs at the end.
PHASES=()
phase_start=$(date +%s)
job_start=$phase_start
phase_done() {  # phase_done NAME: records the time since the previous phase ended
  local now; now=$(date +%s)
  PHASES+=("$(printf '%-38s %5d s' "$1" $((now - phase_start)))")
  phase_start=$now
}
if [ "${SKIP_INSTALL:-0}" != 1 ]; then bash scripts/install-deps.sh; phase_done "install dependencies"; fi
if [ "${SKIP_BUILD:-0}" != 1 ]; then bash scripts/build.sh; phase_done "build"; fi
BIN=${BUILD_DIR:-build}
REDS=$BIN/model/reds
SIM=$BIN/sim/reds-sim
SERVER=$BIN/server/reds-server
CLIENT=$BIN/client/reds-client
LIVE=$BIN/client/reds-mujoco-demo
for b in "$REDS" "$SIM" "$SERVER" "$CLIENT" "$LIVE"; do
  [ -x "$b" ] || { echo "demo: $b is missing (scripts/build.sh)" >&2; exit 1; }
done
TEST_EXPERT_SEED=5000
TEST_SUBOPT_SEED=6000

# Everything the trained model depends on; a second run with the same key
# reuses data and model.
KEY="task=$TASK steps=$STEPS cameras=$CAMERAS expert=$N_EXPERT subopt=$N_SUBOPT test=$N_TEST"
MODEL_DIR=$OUT/models/$TASK/1
CACHED=0
if [ "$RETRAIN" = 0 ] && [ -f "$OUT/cache-key" ] && [ "$(cat "$OUT/cache-key")" = "$KEY" ] &&
   [ -f "$MODEL_DIR/manifest.json" ]; then
  CACHED=1
fi

if [ "$CACHED" = 1 ]; then
  echo "== 1/6 demonstration data: reused ($OUT/train, $OUT/test; --retrain to start over)"
  rm -rf "$OUT/live" "$OUT/server-data"
else
  rm -rf "$OUT"
  mkdir -p "$OUT/models"
  echo "== 1/6 demonstration data: $TASK, $N_EXPERT expert + $N_SUBOPT suboptimal training episodes, $N_TEST + $N_TEST held out"
  $SIM generate --task "$TASK" --episodes "$N_EXPERT" --policy expert --seed 1 --out "$OUT/train" 2>/dev/null
  $SIM generate --task "$TASK" --episodes "$N_SUBOPT" --policy suboptimal --seed 1000 --out "$OUT/train" 2>/dev/null
  $SIM generate --task "$TASK" --episodes "$N_TEST" --policy expert --seed $TEST_EXPERT_SEED --out "$OUT/test" 2>/dev/null
  $SIM generate --task "$TASK" --episodes "$N_TEST" --policy suboptimal --seed $TEST_SUBOPT_SEED --out "$OUT/test" 2>/dev/null
fi
phase_done "1 demonstration data (sim)"

PORT=${PORT:-50151}
ADDRESS=127.0.0.1:$PORT
echo "== 2/6 reds-server on $ADDRESS (models $OUT/models, datasets and jobs $OUT/server-data)"
$SERVER --repository "$OUT/models" --data_root "$OUT/server-data" --address "$ADDRESS" \
  --metrics_address "" --train_threads "$(nproc)" > "$OUT/server.log" 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do
  $CLIENT health --server "$ADDRESS" > /dev/null 2>&1 && break
  kill -0 $SERVER_PID 2>/dev/null || { cat "$OUT/server.log"; echo "demo: reds-server exited" >&2; exit 1; }
  sleep 0.2
done
$CLIENT health --server "$ADDRESS"
cli() { $CLIENT --server "$ADDRESS" --deadline_ms 60000 "$@"; }

if [ "$CACHED" = 1 ]; then
  echo "== 3/6 training: reused $MODEL_DIR ($KEY)"
else
  echo "== 3/6 training through the service: upload, then a Train job ($STEPS steps, quick preset, cameras $CAMERAS)"
  cli upload --data "$OUT/train" --dataset demos
  cli train --model "$TASK" --datasets demos --preset quick --steps "$STEPS" --cameras "$CAMERAS"
  echo "$KEY" > "$OUT/cache-key"
fi
for _ in $(seq 1 150); do
  cli list 2>/dev/null | grep -q "version 1  READY" && break
  sleep 0.2
done
cli list
phase_done "3 training (Train RPC)"

echo "== 4/6 evaluation on the held-out episodes"
$REDS eval --model "$MODEL_DIR" --data "$OUT/test" | tee "$OUT/eval.txt"
echo "-- with the monotonic subtask cursor"
$REDS eval --model "$MODEL_DIR" --data "$OUT/test" --monotonic | tee "$OUT/eval_monotonic.txt"
phase_done "4 evaluation"

# The first held-out suboptimal episode that failed: its seed replays it live.
FAILED_SEED=""
for i in $(seq 0 $((N_TEST - 1))); do
  id=$(jq -r ".episodes[$((N_TEST + i))]" "$OUT/test/manifest.json")
  if [ "$(jq .failed_from "$OUT/test/$id/episode.json")" -ge 0 ]; then
    FAILED_SEED=$((TEST_SUBOPT_SEED + i))
    break
  fi
done
[ -n "$FAILED_SEED" ] || FAILED_SEED=$TEST_SUBOPT_SEED
echo "== 5/6 live MuJoCo episodes streamed to the server (reds-mujoco-demo)"
echo "-- held-out expert, seed $TEST_EXPERT_SEED"
$LIVE --server "$ADDRESS" --model "$TASK" --task "$TASK" --policy expert --seed $TEST_EXPERT_SEED \
  --max_steps $LIVE_STEPS --quiet --out "$OUT/live/expert" 2>/dev/null | tee "$OUT/live_expert.txt"
echo "-- held-out suboptimal (a failing one), seed $FAILED_SEED, monotonic cursor"
$LIVE --server "$ADDRESS" --model "$TASK" --task "$TASK" --policy suboptimal --seed "$FAILED_SEED" \
  --max_steps $LIVE_STEPS --monotonic --quiet --out "$OUT/live/suboptimal" 2>/dev/null | tee "$OUT/live_suboptimal.txt"
cp "$OUT/live/expert/reward.png" "$OUT/expert.png"
cp "$OUT/live/suboptimal/reward.png" "$OUT/suboptimal.png"
phase_done "5 live episodes (reds-mujoco-demo)"

kill -TERM $SERVER_PID
wait $SERVER_PID 2>/dev/null || true
trap - EXIT

# 6. The report.
{
  echo "# Demo report: $TASK ($(date -u +%Y-%m-%d))"
  echo
  echo "Model: $MODEL_DIR, trained through the Train RPC ($KEY)."
  echo
  echo "## Held-out episodes (reds eval; EPIC: lower is better)"
  echo
  echo "Per-window argmax subtask:"
  echo
  sed -n '/^|/p' "$OUT/eval.txt" | awk '/^\| split \| cursor P/ { print ""; print "Failure detection:"; print "" } { print }'
  echo
  echo "Monotonic subtask cursor:"
  echo
  sed -n '/^|/p' "$OUT/eval_monotonic.txt" | awk '/^\| split \| cursor P/ { exit } { print }'
  echo
  echo "## Live episodes through the service (reds-mujoco-demo)"
  echo
  echo '```'
  cat "$OUT/live_expert.txt" "$OUT/live_suboptimal.txt"
  echo '```'
  echo
  echo "![expert](live/expert/reward.png)"
  echo "![suboptimal](live/suboptimal/reward.png)"
} > "$OUT/report.md"
phase_done "6 report"

echo
echo "== done in $(( $(date +%s) - job_start )) s"
printf '  %s\n' "${PHASES[@]}"
echo "outputs:"
echo "  report               $OUT/report.md"
echo "  evaluation tables    $OUT/eval.txt $OUT/eval_monotonic.txt"
echo "  reward plots (PNG)   $OUT/expert.png $OUT/suboptimal.png (live episodes)"
echo "  videos (MP4)         $OUT/live/expert/episode.mp4 $OUT/live/suboptimal/episode.mp4"
echo "  per-step CSVs        $OUT/live/expert/steps.csv $OUT/live/suboptimal/steps.csv"
echo "  model                $MODEL_DIR"
echo "  server log           $OUT/server.log"
