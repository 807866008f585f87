#!/usr/bin/env bash
# The planner on push's validation seeds with the monotonic subtask cursor:
# M0, the default and M2 (the models of control-out/push), a server of its own.
# The record of the run in docs/CONTROL.md (it ran with copies of the
# binaries of 52359be): needs scripts/control_loop.sh --task push's models in
# control-out/push. BUILD_DIR [build].
set -x
cd "$(dirname "$0")/../../.."
B=${BUILD_DIR:-build}
OUT=control-out/push-monotonic
mkdir -p $OUT/data
PORT=$((20000 + RANDOM % 20000))
$B/server/reds-server --repository control-out/push/models --data_root $OUT/data --address 127.0.0.1:$PORT \
  --metrics_address "" --version_policy all --train_threads 1 >> $OUT/server.log 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true; wait $SERVER_PID 2>/dev/null || true' EXIT
sleep 5
for spec in served:push@1 served:push-labelled@1 served:push@3; do
  echo "== $(date +%H:%M:%S) validation 70001-70010: planner on $spec, monotonic"
  $B/client/reds-control plan --server 127.0.0.1:$PORT --task push --reward $spec --seeds 70001-70010 \
    --split validation --out $OUT/campaign --method mppi --monotonic --expert_reference --videos failed --quiet 2>&1 | grep -v '^I20'
done
$B/client/reds-control summary --in $OUT/campaign > /dev/null
echo "== $(date +%H:%M:%S) done: $OUT/campaign/summary.md"
