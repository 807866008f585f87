#!/usr/bin/env bash
# The REDS loop and a canary rollout against a running, TLS-secured server,
# from the command line only (docs/SERVER.md, "Lifecycle"):
#   certificates and tokens -> reds-server --tls_* --tokens --data_root
#   -> upload demonstrations (+ a few labelled failures) -> train M0 (watched)
#   -> upload unlabelled rollouts -> relabel them with M0 -> fine-tune M1
#   -> label stable = M0, canary M1 at 10 % -> promote -> roll back
#   -> SIGKILL during a training job, restart: the job continues from its last
#      checkpoint; cancelled, it publishes nothing and its checkpoint goes.
#
#   scripts/lifecycle.sh [--task push] [--steps 1500] [--out lifecycle-out]
#   scripts/lifecycle.sh --reduced     # CI: 4 + 2 episodes, 20 steps
# Needs the build (scripts/build.sh), openssl and jq.
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=push
STEPS=1500
N_EXPERT=30
N_SUBOPT=10
N_ROLLOUTS=30
CHECKPOINT_EVERY=200
OUT=lifecycle-out
while [ $# -gt 0 ]; do
  case "$1" in
    --task) TASK=$2; shift 2 ;;
    --steps) STEPS=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    --reduced) STEPS=20; N_EXPERT=4; N_SUBOPT=2; N_ROLLOUTS=2; CHECKPOINT_EVERY=10; shift ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "lifecycle: unknown flag $1" >&2; exit 2 ;;
  esac
done
BIN=${BUILD_DIR:-build}
SIM=$BIN/sim/reds-sim
SERVER=$BIN/server/reds-server
CLIENT=$BIN/client/reds-client
[ -x "$SERVER" ] && [ -x "$CLIENT" ] && [ -x "$SIM" ] || { echo "lifecycle: build first (scripts/build.sh)" >&2; exit 1; }
rm -rf "$OUT"; mkdir -p "$OUT/models" "$OUT/certs"
PORT=${PORT:-$((20000 + RANDOM % 20000))}

echo "== certificates (a private CA, server certificate for 127.0.0.1) and tokens"
(
  cd "$OUT/certs"
  key="-newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes"
  openssl req -x509 $key -keyout ca.key -out ca.pem -days 7 -subj /CN=reds-lifecycle-ca
  openssl req $key -keyout server.key -out server.csr -subj /CN=localhost
  printf 'subjectAltName=IP:127.0.0.1,DNS:localhost\n' > san.ext
  openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 7 -extfile san.ext
) > "$OUT/certs/openssl.log" 2>&1
ADMIN_TOKEN=$(openssl rand -hex 24)
echo "$ADMIN_TOKEN" > "$OUT/admin.token"
chmod 600 "$OUT/admin.token"
echo "ops admin $($SERVER --hash_token "$ADMIN_TOKEN")" > "$OUT/tokens.txt"

start_server() {
  $SERVER --repository "$OUT/models" --data_root "$OUT/data" --address "127.0.0.1:$PORT" \
    --metrics_address "" --version_policy all --tls_cert "$OUT/certs/server.pem" \
    --tls_key "$OUT/certs/server.key" --tokens "$OUT/tokens.txt" --train_threads 2 \
    --train_checkpoint_every "$CHECKPOINT_EVERY" \
    >> "$OUT/server.log" 2>&1 &
  SERVER_PID=$!
  for _ in $(seq 1 100); do
    cli jobs > /dev/null 2>&1 && return 0
    sleep 0.2
  done
  echo "lifecycle: the server did not come up (see $OUT/server.log)" >&2; exit 1
}
cli() { $CLIENT --server "127.0.0.1:$PORT" --tls_ca "$OUT/certs/ca.pem" --token_file "$OUT/admin.token" \
  --deadline_ms 60000 "$@"; }
trap 'kill -9 $SERVER_PID 2>/dev/null || true' EXIT
start_server
echo "server on 127.0.0.1:$PORT (TLS, tokens)"

echo "== data: $N_EXPERT expert + $N_SUBOPT labelled suboptimal $TASK episodes, $N_ROLLOUTS unlabelled rollouts"
$SIM generate --task "$TASK" --policy expert --seed 1 --episodes "$N_EXPERT" --out "$OUT/local/demos" > "$OUT/sim.log" 2>&1
$SIM generate --task "$TASK" --policy suboptimal --seed 10001 --episodes "$N_SUBOPT" --out "$OUT/local/demos" >> "$OUT/sim.log" 2>&1
$SIM generate --task "$TASK" --policy suboptimal --seed 60001 --episodes "$N_ROLLOUTS" --out "$OUT/local/rollouts" >> "$OUT/sim.log" 2>&1
cli upload --data "$OUT/local/demos" --dataset demos
cli upload --data "$OUT/local/rollouts" --dataset rollouts
cli datasets

echo "== train M0 ($STEPS steps)"
cli train --model "$TASK" --datasets demos --steps "$STEPS"
echo "== relabel the rollouts with M0, fine-tune M1 on demonstrations + relabelled rollouts"
cli relabel --model "$TASK" --version 1 --dataset rollouts --output_dataset rollouts_m0
cli train --model "$TASK" --datasets demos,rollouts_m0 --base_version 1 --steps "$STEPS"
cli list

echo "== rollout: stable = 1, canary 2 at 10 %, promote, roll back"
cli label --model "$TASK" --label stable --version 1
cli canary --model "$TASK" --version 2 --share 0.1
cli promote --model "$TASK"
cli rollback --model "$TASK"
cli jobs

echo "== SIGKILL during a training job after its first checkpoint, then restart"
JOB=$(cli train --model "$TASK" --datasets demos --steps 100000 --no_wait | grep -o 'job-[0-9]*')
CHECKPOINT="$OUT/data/.jobs/checkpoints/$JOB/checkpoint.json"
for _ in $(seq 1 600); do
  [ -f "$CHECKPOINT" ] && break
  sleep 0.3
done
[ -f "$CHECKPOINT" ] || { echo "lifecycle: job $JOB wrote no checkpoint" >&2; exit 1; }
kill -9 $SERVER_PID
wait $SERVER_PID 2>/dev/null || true
STEP=$(jq .step "$CHECKPOINT")
start_server
cli jobs | tee "$OUT/jobs_after_restart.txt"
grep -q "^$JOB .*run again after 1 restart" "$OUT/jobs_after_restart.txt" \
  || { echo "lifecycle: the killed job was not queued again" >&2; exit 1; }
for _ in $(seq 1 200); do
  grep -q "resuming from the checkpoint in .*$JOB at step" "$OUT/server.log" && break
  sleep 0.3
done
grep "resuming from the checkpoint in .*$JOB at step" "$OUT/server.log" | tail -n 1 | grep -q "at step $STEP " \
  || { echo "lifecycle: job $JOB did not continue from its checkpoint (step $STEP)" >&2; exit 1; }
echo "job $JOB continues from its checkpoint at step $STEP; cancelling it"
cli cancel --job "$JOB"
for _ in $(seq 1 200); do
  cli jobs | grep -q "^$JOB .*CANCELLED" && break
  sleep 0.3
done
cli jobs | grep -q "^$JOB .*CANCELLED" || { echo "lifecycle: job $JOB did not end CANCELLED" >&2; exit 1; }
if ls -d "$OUT/models/$TASK"/3* > /dev/null 2>&1; then
  echo "lifecycle: a partial version 3 is visible after the kill" >&2; exit 1
fi
[ ! -e "$OUT/data/.jobs/checkpoints/$JOB" ] || { echo "lifecycle: the cancelled job's checkpoint is left" >&2; exit 1; }
cli list
kill -TERM $SERVER_PID
wait $SERVER_PID 2>/dev/null || true
trap - EXIT
echo "== done: models in $OUT/models, audit log $OUT/models/$TASK/audit.log, server log $OUT/server.log"
