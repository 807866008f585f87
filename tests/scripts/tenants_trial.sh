#!/usr/bin/env bash
# Two labs on one server, tried as each would with its own token and the
# command-line client (docs/SERVER.md "Tenants"). Lab A uploads a dataset,
# trains a model, labels it, starts a canary and scores an episode. Lab B
# then runs every command of the client against everything lab A has, by
# the names lab A used, and against nothing: every answer must be the one a
# name that exists nowhere gets (NOT_FOUND or an empty list, the same
# message once the name is replaced), and nothing lab B is shown may name
# lab A's model, dataset, caller or tenant. Lab B's own model of the same
# name then trains and serves beside lab A's. Exit 0 when every check holds.
#
# Usage: tenants_trial.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=$(cd "${1:?usage: tenants_trial.sh BUILD_DIR}" && pwd)
REDS=$BUILD_DIR/model/reds
SERVER=$BUILD_DIR/server/reds-server
CLIENT=$BUILD_DIR/client/reds-client
OUT=$(mktemp -d)
PID=""
cleanup() { [ -n "$PID" ] && kill -9 "$PID" 2>/dev/null; wait 2>/dev/null || true; [ -n "${KEEP:-}" ] || rm -rf "$OUT"; }
trap cleanup EXIT
fail() { echo "FAIL: $*"; tail -n 20 "$OUT/server.log"; exit 1; }

"$REDS" synth --out "$OUT/demos" --episodes 4 --size 32 > "$OUT/synth.log" 2>&1 || fail "synth"
EPISODE=$(find "$OUT/demos" -maxdepth 1 -name 'ep_*' | sort | head -n 1)
A_TOKEN=lab-a-secret-$RANDOM
B_TOKEN=lab-b-secret-$RANDOM
{
  echo "alice_ci admin $("$SERVER" --hash_token "$A_TOKEN") lab_alpha"
  echo "bob_ci admin $("$SERVER" --hash_token "$B_TOKEN") lab_beta"
} > "$OUT/tokens"
mkdir -p "$OUT/repo"
ADDRESS=127.0.0.1:$((20000 + RANDOM % 20000))
OMP_NUM_THREADS=1 "$SERVER" --repository "$OUT/repo" --data_root "$OUT/data" --address "$ADDRESS" \
  --metrics_address "" --tokens "$OUT/tokens" --poll_interval 1s --train_threads 1 \
  --score_threads 1 > "$OUT/server.log" 2>&1 &
PID=$!
for _ in $(seq 1 150); do "$CLIENT" --server "$ADDRESS" health > /dev/null 2>&1 && break; sleep 0.2; done

as() {  # as TOKEN ARGS...: the client with TOKEN; prints its output and exit code
  local token=$1; shift
  set +e
  REDS_TOKEN=$token "$CLIENT" --server "$ADDRESS" --deadline_ms 120000 "$@" 2>&1
  echo "exit $?"
  set -e
}

# Lab A works as usual.
as "$A_TOKEN" upload --data "$OUT/demos" --dataset secret_demos > "$OUT/a.log"
as "$A_TOKEN" train --model secret_arm --datasets secret_demos --steps 4 --batch 4 >> "$OUT/a.log"
as "$A_TOKEN" label --model secret_arm --label stable --version 1 >> "$OUT/a.log"
as "$A_TOKEN" score --model secret_arm --episode "$EPISODE" >> "$OUT/a.log"
grep -q "published model secret_arm version 1\|secret_arm.*version 1" "$OUT/a.log" || fail "lab A's training: $(cat "$OUT/a.log")"
[ "$(grep -c '^exit 0' "$OUT/a.log")" = 4 ] || fail "lab A's own calls: $(cat "$OUT/a.log")"

# Lab B, by lab A's names and by names that exist nowhere.
probe() {  # probe NAME_MODEL NAME_DATASET JOB: every command of the client
  local m=$1 d=$2 j=$3
  as "$B_TOKEN" list
  as "$B_TOKEN" datasets
  as "$B_TOKEN" jobs
  as "$B_TOKEN" score --model "$m" --episode "$EPISODE"
  as "$B_TOKEN" episode --model "$m" --episode "$EPISODE"
  as "$B_TOKEN" score --model "$m" --label stable --episode "$EPISODE"
  as "$B_TOKEN" label --model "$m" --label stable --version 1
  as "$B_TOKEN" unlabel --model "$m" --label stable
  as "$B_TOKEN" canary --model "$m" --version 1 --share 0.5
  as "$B_TOKEN" promote --model "$m"
  as "$B_TOKEN" rollback --model "$m"
  as "$B_TOKEN" delete-dataset --dataset "$d"
  as "$B_TOKEN" train --model "$m" --datasets "$d" --steps 2 --no_wait
  as "$B_TOKEN" relabel --model "$m" --dataset "$d" --no_wait
  as "$B_TOKEN" watch --job "$j"
  as "$B_TOKEN" cancel --job "$j"
}
probe secret_arm secret_demos job-000001 | sed -e 's/secret_arm/NAME/g; s/secret_demos/DATA/g' > "$OUT/b-theirs.log"
probe other_arm other_demos job-000777 | sed -e 's/other_arm/NAME/g; s/other_demos/DATA/g; s/job-000777/job-000001/g' \
  > "$OUT/b-nowhere.log"
# Lines that differ only in timings are the same answer.
strip() { sed -E 's/[0-9]+(\.[0-9]+)? ?(ms|us|s)\b/T/g' "$1"; }
diff <(strip "$OUT/b-theirs.log") <(strip "$OUT/b-nowhere.log") > "$OUT/diff" \
  || fail "lab A's objects answer lab B differently from absent ones: $(cat "$OUT/diff")"
grep -q "NOT_FOUND" "$OUT/b-theirs.log" || fail "no NOT_FOUND in lab B's answers: $(cat "$OUT/b-theirs.log")"
probe secret_arm secret_demos job-000001 > "$OUT/b-raw.log"
for trace in alice_ci lab_alpha "$OUT" ; do
  if sed -e 's/secret_arm//g; s/secret_demos//g' "$OUT/b-raw.log" | grep -q -- "$trace"; then
    fail "lab B was shown '$trace': $(grep -- "$trace" "$OUT/b-raw.log")"
  fi
done
# The only places lab A's names appear are where lab B itself typed them.
if grep -v "NOT_FOUND" "$OUT/b-raw.log" | grep -q "secret_"; then
  fail "lab A's names in an answer that is not a NOT_FOUND: $(grep -v NOT_FOUND "$OUT/b-raw.log" | grep secret_)"
fi

# Lab B's own model of the same name, beside lab A's.
as "$B_TOKEN" upload --data "$OUT/demos" --dataset secret_demos > "$OUT/b-own.log"
as "$B_TOKEN" train --model secret_arm --datasets secret_demos --steps 2 --batch 4 >> "$OUT/b-own.log"
as "$B_TOKEN" list >> "$OUT/b-own.log"
[ "$(grep -c '^exit 0' "$OUT/b-own.log")" = 3 ] || fail "lab B's own model: $(cat "$OUT/b-own.log")"
A_LIST=$(as "$A_TOKEN" list)
B_LIST=$(as "$B_TOKEN" list)
grep -q "stable=1" <<< "$A_LIST" || fail "lab A's label is gone: $A_LIST"
if grep -q "stable" <<< "$B_LIST"; then fail "lab B sees a label it never set: $B_LIST"; fi
[ -d "$OUT/repo/.tenants/lab_alpha/secret_arm/1" ] && [ -d "$OUT/repo/.tenants/lab_beta/secret_arm/1" ] \
  || fail "each tenant's version is not in its own folder: $(find "$OUT/repo" -maxdepth 3)"
echo "PASS: lab B found no trace of lab A ($(grep -c NOT_FOUND "$OUT/b-theirs.log") NOT_FOUND answers, the same as for absent names)"
