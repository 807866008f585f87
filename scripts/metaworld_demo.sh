#!/usr/bin/env bash
# The main job (scripts/demo.sh) on a Meta-World task, through the service the
# way a lab uses it (docs/METAWORLD.md, "The main job on Meta-World"):
#   1. install (the Debian packages and the Meta-World extra) and build;
#   2. make data with reds_metaworld (Meta-World's scripted experts and
#      perturbed rollouts, the paper's subtasks, corner camera, 64 x 64):
#      training experts and rollouts, held-out experts and rollouts whose
#      perturbation modes and noise level no training rollout used;
#   3. start reds-server, upload the two training sets (DatasetService) and
#      train through the Train RPC (JobService, quick preset), watching its
#      progress; the server publishes the model as version 1;
#   4. evaluate it on the held-out episodes (EPIC against the labels and
#      against Meta-World's dense reward, subtask precision);
#   5. run live Meta-World episodes with the Python client (python -m
#      reds_metaworld live), a held-out expert and a failing held-out rollout,
#      streaming every frame to the server as it is rendered: reward plots
#      (PNG), videos (MP4), per-step CSVs, control-loop latency;
#   6. write a short report (report.md).
# A second run reuses the data and the trained model (same settings) and only
# serves, evaluates and replays.
#
# Flags: --reduced (a tiny run for CI: 2 + 1 training episodes of 50 steps,
# 20 training steps, push only), --retrain (ignore the cached model).
# Environment knobs: OUT (default metaworld-demo-out), TASK (default push;
# `python -m reds_metaworld tasks` lists them), MODEL (default mw-TASK),
# STEPS (training steps, default 2000), MAX_STEPS (steps per episode, default
# 150; 250 is the paper's length), N_EXPERT / N_SUBOPT (training episodes,
# default 20 / 20), N_TEST (held-out experts and rollouts each, default 6),
# JOBS (generation processes at once, default nproc), PORT (default 50152),
# SKIP_INSTALL=1, SKIP_BUILD=1, BUILD_DIR (default build).
set -euo pipefail
cd "$(dirname "$0")/.."
REDUCED=0
RETRAIN=0
for arg in "$@"; do
  case "$arg" in
    --reduced) REDUCED=1 ;;
    --retrain) RETRAIN=1 ;;
    -h|--help) sed -n '2,30p' "$0"; exit 0 ;;
    *) echo "metaworld_demo: unknown flag $arg" >&2; exit 2 ;;
  esac
done
OUT=${OUT:-metaworld-demo-out}
TASK=${TASK:-push}
MODEL=${MODEL:-mw-$TASK}
STEPS=${STEPS:-2000}
MAX_STEPS=${MAX_STEPS:-150}
N_EXPERT=${N_EXPERT:-20}
N_SUBOPT=${N_SUBOPT:-20}
N_TEST=${N_TEST:-6}
JOBS=${JOBS:-$(nproc)}
if [ "$REDUCED" = 1 ]; then
  N_EXPERT=2; N_SUBOPT=1; N_TEST=1; STEPS=${STEPS_REDUCED:-20}; MAX_STEPS=50
fi
CAMERAS=corner
SIZE=64
# Training rollouts and held-out rollouts are perturbed in different ways
# (docs/METAWORLD.md, "Suboptimal rollouts").
TRAIN_MODES=noise,stop,back
TRAIN_NOISE=0.5,0.75
TEST_MODES=stop_retreat,wrong_target,random,noise
TEST_NOISE=1.0
TRAIN_EXPERT_SEED=0
TRAIN_SUBOPT_SEED=1000
TEST_EXPERT_SEED=5000
TEST_SUBOPT_SEED=6000

PHASES=()
phase_start=$(date +%s)
job_start=$phase_start
phase_done() {  # phase_done NAME: records the time since the previous phase ended
  local now; now=$(date +%s)
  PHASES+=("$(printf '%-38s %5d s' "$1" $((now - phase_start)))")
  phase_start=$now
}
if [ "${SKIP_INSTALL:-0}" != 1 ]; then
  bash scripts/install-deps.sh
  bash scripts/install-deps.sh --metaworld
  phase_done "install dependencies"
fi
if [ "${SKIP_BUILD:-0}" != 1 ]; then
  BUILD_TARGETS="reds reds-server reds-client reds_python_client" bash scripts/build.sh
  phase_done "build"
fi
BIN=${BUILD_DIR:-build}
REDS=$BIN/model/reds
SERVER=$BIN/server/reds-server
CLIENT=$BIN/client/reds-client
for b in "$REDS" "$SERVER" "$CLIENT"; do
  [ -x "$b" ] || { echo "metaworld_demo: $b is missing (scripts/build.sh)" >&2; exit 1; }
done
[ -f "$BIN/client/python/reds/v1/reward_pb2_grpc.py" ] || {
  echo "metaworld_demo: the Python stubs are missing in $BIN/client/python (build target reds_python_client)" >&2
  exit 1
}
PY=.venv-metaworld/bin/python
[ -x "$PY" ] || { echo "metaworld_demo: no $PY (bash scripts/install-deps.sh --metaworld)" >&2; exit 1; }
"$PY" -c 'import grpc, cv2, metaworld' 2>/dev/null || {
  echo "metaworld_demo: $PY lacks grpcio, opencv or metaworld (bash scripts/install-deps.sh --metaworld brings it to the pins)" >&2
  exit 1
}
# reds_metaworld and reds_client from the source tree, the generated reds.v1
# stubs from the build.
# BUILD_DIR may be absolute (CTest passes CMAKE_BINARY_DIR) or relative.
case $BIN in /*) BIN_ABS=$BIN ;; *) BIN_ABS=$PWD/$BIN ;; esac
export PYTHONPATH=$PWD/client/python:$PWD/client/python/metaworld:$BIN_ABS/client/python
export MUJOCO_GL=${MUJOCO_GL:-egl}
mw() { "$PY" -m reds_metaworld "$@"; }

KEY="task=$TASK steps=$STEPS max_steps=$MAX_STEPS expert=$N_EXPERT subopt=$N_SUBOPT test=$N_TEST cameras=$CAMERAS size=$SIZE"
MODEL_DIR=$OUT/models/$MODEL/1
CACHED=0
if [ "$RETRAIN" = 0 ] && [ -f "$OUT/cache-key" ] && [ "$(cat "$OUT/cache-key")" = "$KEY" ] &&
   [ -f "$MODEL_DIR/manifest.json" ]; then
  CACHED=1
fi

if [ "$CACHED" = 1 ]; then
  echo "== 1/6 Meta-World data: reused ($OUT/train, $OUT/test; --retrain to start over)"
  rm -rf "$OUT/live" "$OUT/server-data"
else
  rm -rf "$OUT"
  mkdir -p "$OUT/models" "$OUT/logs"
  echo "== 1/6 Meta-World data: $TASK, $N_EXPERT expert + $N_SUBOPT suboptimal training episodes, $N_TEST + $N_TEST held out ($MAX_STEPS steps, $CAMERAS camera, ${SIZE}x$SIZE, $JOBS at a time)"
  gen() {  # gen NAME ARGS...: one generation, its progress in logs/NAME.log
    local name=$1; shift
    mw generate --task "$TASK" --max_steps "$MAX_STEPS" --cameras "$CAMERAS" --size "$SIZE" "$@" \
      > "$OUT/logs/$name.log" 2>&1 || { tail -n 20 "$OUT/logs/$name.log" >&2; return 1; }
    tail -n 1 "$OUT/logs/$name.log"
  }
  # Three folders (one writer each), at most JOBS at a time.
  pids=()
  start_job() {
    while [ "$(jobs -rp | wc -l)" -ge "$JOBS" ]; do wait -n || true; done
    "$@" &
    pids+=($!)
  }
  start_job gen train_experts --episodes "$N_EXPERT" --policy expert --seed $TRAIN_EXPERT_SEED \
    --out "$OUT/train/experts"
  start_job gen train_rollouts --episodes "$N_SUBOPT" --policy suboptimal --seed $TRAIN_SUBOPT_SEED \
    --modes $TRAIN_MODES --noise_levels $TRAIN_NOISE --out "$OUT/train/rollouts"
  gen_test() {  # held-out experts, then rollouts, into one folder
    gen test_experts --episodes "$N_TEST" --policy expert --seed $TEST_EXPERT_SEED --out "$OUT/test" &&
      gen test_rollouts --episodes "$N_TEST" --policy suboptimal --seed $TEST_SUBOPT_SEED \
        --modes $TEST_MODES --noise_levels $TEST_NOISE --out "$OUT/test"
  }
  start_job gen_test
  failed=0
  for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
  [ "$failed" = 0 ] || { echo "metaworld_demo: generating the data failed (logs in $OUT/logs)" >&2; exit 1; }
fi
phase_done "1 Meta-World data (reds_metaworld)"

PORT=${PORT:-50152}
ADDRESS=127.0.0.1:$PORT
echo "== 2/6 reds-server on $ADDRESS (models $OUT/models, datasets and jobs $OUT/server-data)"
$SERVER --repository "$OUT/models" --data_root "$OUT/server-data" --address "$ADDRESS" \
  --metrics_address "" --train_threads "$(nproc)" > "$OUT/server.log" 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true' EXIT
for _ in $(seq 1 150); do
  $CLIENT health --server "$ADDRESS" > /dev/null 2>&1 && break
  kill -0 $SERVER_PID 2>/dev/null || { cat "$OUT/server.log"; echo "metaworld_demo: reds-server exited" >&2; exit 1; }
  sleep 0.2
done
$CLIENT health --server "$ADDRESS"
cli() { $CLIENT --server "$ADDRESS" --deadline_ms 60000 "$@"; }

if [ "$CACHED" = 1 ]; then
  echo "== 3/6 training: reused $MODEL_DIR ($KEY)"
else
  echo "== 3/6 training through the service: upload, then a Train job ($STEPS steps, quick preset, camera $CAMERAS)"
  cli upload --data "$OUT/train/experts" --dataset mw_experts
  cli upload --data "$OUT/train/rollouts" --dataset mw_rollouts
  cli train --model "$MODEL" --datasets mw_experts,mw_rollouts --preset quick --steps "$STEPS" \
    --cameras "$CAMERAS"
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

# The held-out episodes' seeds (experts skip seeds they never solve): the
# first expert, and the first rollout that failed after some progress (its
# failure phase starts after step 0; else the first that failed), replay live.
side=$OUT/test/metaworld_episodes.jsonl
EXPERT_SEED=$(jq -r 'select(.policy == "expert") | .seed' "$side" | head -n 1)
FAILED_SEED=$(jq -r 'select(.policy == "suboptimal" and .failed_from > 0) | .seed' "$side" | head -n 1)
[ -n "$FAILED_SEED" ] ||
  FAILED_SEED=$(jq -r 'select(.policy == "suboptimal" and .failed_from >= 0) | .seed' "$side" | head -n 1)
[ -n "$FAILED_SEED" ] || FAILED_SEED=$TEST_SUBOPT_SEED
live() {  # live NAME ARGS...: one live episode into live/NAME, its summary in live_NAME.txt
  local name=$1; shift
  mw live --server "$ADDRESS" --model "$MODEL" --task "$TASK" --max_steps "$MAX_STEPS" --quiet \
    --out "$OUT/live/$name" "$@" | tee "$OUT/live_$name.txt"
}
echo "== 5/6 live Meta-World episodes streamed to the server (python -m reds_metaworld live)"
echo "-- held-out expert, seed $EXPERT_SEED"
live expert --policy expert --seed "$EXPERT_SEED"
echo "-- held-out rollout (a failing one), seed $FAILED_SEED, monotonic cursor"
live suboptimal --policy suboptimal --seed "$FAILED_SEED" --modes $TEST_MODES \
  --noise_levels $TEST_NOISE --monotonic
cp "$OUT/live/expert/reward.png" "$OUT/expert.png"
cp "$OUT/live/suboptimal/reward.png" "$OUT/suboptimal.png"
phase_done "5 live episodes (Python client)"

kill -TERM $SERVER_PID
wait $SERVER_PID 2>/dev/null || true
trap - EXIT

# 6. The report.
{
  echo "# Meta-World demo report: $TASK ($(date -u +%Y-%m-%d))"
  echo
  echo "Model: $MODEL_DIR, trained through the Train RPC ($KEY)."
  echo "Held-out rollouts: modes $TEST_MODES, noise $TEST_NOISE (training rollouts: $TRAIN_MODES, noise $TRAIN_NOISE)."
  echo
  echo "## Held-out episodes (reds eval; EPIC: lower is better; \"dense\" is Meta-World's reward)"
  echo
  echo "Per-window argmax subtask:"
  echo
  sed -n '/^|/p' "$OUT/eval.txt" | awk '/^\| split \| cursor P/ { print ""; print "Failure detection:"; print "" } { print }'
  echo
  echo "Monotonic subtask cursor:"
  echo
  sed -n '/^|/p' "$OUT/eval_monotonic.txt" | awk '/^\| split \| cursor P/ { exit } { print }'
  echo
  echo "## Live episodes through the service (python -m reds_metaworld live)"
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
echo "  videos               $(ls "$OUT"/live/expert/episode.* "$OUT"/live/suboptimal/episode.* | tr '\n' ' ')"
echo "  per-step CSVs        $OUT/live/expert/steps.csv $OUT/live/suboptimal/steps.csv"
echo "  model                $MODEL_DIR"
echo "  server log           $OUT/server.log"
