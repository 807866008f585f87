#!/usr/bin/env bash
# The control campaign of docs/CONTROL.md for one task, through reds-server
# only (DatasetService, Train RPC, Relabel RPC, Score stream, ScoreEpisode):
#
#   1. data: 30 scripted expert demonstrations (+ 10 labelled suboptimal
#      episodes for the default model);
#   2. M0 = version 1 of model TASK, trained on the experts alone (no failure
#      labels: the paper's protocol); the default = version 1 of TASK-labelled,
#      trained on experts + labelled failures (today's default);
#   3. round k = 1, 2: the planner acts with M(k-1) on the loop seeds; its
#      rollouts (unlabelled) are uploaded, relabelled by M(k-1) (Relabel RPC)
#      and M(k) is fine-tuned from M(k-1) on the experts + those rollouts
#      (Train RPC, base_version): versions 2 (M1) and 3 (M2);
#   4. the planner on validation seeds (to choose settings and between M1 and
#      M2) or on test seeds (reported once) with every reward: M0, M1, M2, the
#      default, the dense and the sparse reward, with the scripted expert as
#      the reference of the exploitation figures; summary.md.
#   4b. (--phase outcome, not part of all) round 2 again with a relabel that
#      knows each rollout's recorded outcome: round 2's rollouts relabelled by
#      M1 under --outcome_rule (Relabel RPC failure_rule, docs/TRAINING.md)
#      and M1 fine-tuned on the experts + those: version 4 (M2o, reward m2o).
#   5. (--phase learn, not part of all) SAC on the state with each of
#      --learn_rewards, --learn_seeds training seeds, --learn_steps
#      environment steps each; resumable from the learner's checkpoints;
#      the learner table and curves join summary.md.
#
#   scripts/control_loop.sh --task drawer_open --phase models       # 1-2
#   scripts/control_loop.sh --task drawer_open --phase loop         # 3
#   scripts/control_loop.sh --task drawer_open --phase eval --split validation
#   scripts/control_loop.sh --task drawer_open --phase outcome      # 4b
#   scripts/control_loop.sh --task drawer_open --phase learn        # 5
#   scripts/control_loop.sh --reduced                                # CI: tiny models, 2 episodes
#
# Every phase resumes: data sets, uploads, models and episode records already
# made are kept (reds-control skips records with the same settings).
# Flags: --task T [drawer_open], --out DIR [control-out], --steps N (training
# steps) [1500], --episodes N (per cell) [10], --loop_episodes N [10],
# --split validation|test [validation], --rewards LIST (eval: any of m0, m1,
# m2, m2o, default, oril, rank2reward, ranking, dense, sparse; the baselines
# are trained when first asked for) [m0,m1,m2,default,dense,sparse], --planner
# "FLAGS" (reds-control plan flags) [the docs/CONTROL.md setting of the task],
# --phase models|loop|outcome|eval|all|learn [all], --outcome_rule R (the
# Relabel RPC failure_rule of --phase outcome) [cursor+outcome],
# --learn_rewards LIST (any of the --rewards names)
# [dense,sparse,default,m0,m2], --learn_seeds LIST [0,1,2], --learn_steps N
# [100000], --confidence_penalty P (eval and learn: every served reward pays
# reward - P * (1 - confidence), docs/CONTROL.md "The confidence penalty";
# its records and learner runs sit apart from the unpenalised ones) [none],
# --models LIST (the models of --phase models: m0 and/or default; a reward
# asked for later trains its model then) [m0,default], --render_detail
# reference|fast (the frames of every data set, planner and learner:
# docs/SIM.md "Render detail"; recorded in DIR/render_detail at the first
# call, and a later call on DIR with another one is refused) [reference].
# Environment: TRAIN_THREADS (the server's LibTorch threads per job) [2]: 1
# beside other CPU work (OpenMP threads that spin on a shared core make a
# two-thread training many times slower), BUILD_DIR, PORT.
set -euo pipefail
cd "$(dirname "$0")/.."
TASK=drawer_open
OUT=control-out
STEPS=1500
EPISODES=10
LOOP_EPISODES=10
SPLIT=validation
REWARDS=m0,m1,m2,default,dense,sparse
PHASE=all
LEARN_REWARDS=dense,sparse,default,m0,m2
LEARN_SEEDS=0,1,2
LEARN_STEPS=100000
LEARN_FLAGS=()
N_EXPERT=30
N_SUBOPT=10
REDUCED=0
OUTCOME_RULE=cursor+outcome
PENALTY=""  # --confidence_penalty: none unless asked for
MODELS=m0,default
DETAIL=reference  # --render_detail
PLANNER=""  # below: the setting docs/CONTROL.md chose for the task
while [ $# -gt 0 ]; do
  case "$1" in
    --task) TASK=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    --steps) STEPS=$2; shift 2 ;;
    --episodes) EPISODES=$2; shift 2 ;;
    --loop_episodes) LOOP_EPISODES=$2; shift 2 ;;
    --split) SPLIT=$2; shift 2 ;;
    --rewards) REWARDS=$2; shift 2 ;;
    --planner) PLANNER=$2; shift 2 ;;
    --phase) PHASE=$2; shift 2 ;;
    --reduced) REDUCED=1; shift ;;
    --learn_rewards) LEARN_REWARDS=$2; shift 2 ;;
    --learn_seeds) LEARN_SEEDS=$2; shift 2 ;;
    --learn_steps) LEARN_STEPS=$2; shift 2 ;;
    --outcome_rule) OUTCOME_RULE=$2; shift 2 ;;
    --confidence_penalty) PENALTY=$2; shift 2 ;;
    --models) MODELS=$2; shift 2 ;;
    --render_detail) DETAIL=$2; shift 2 ;;
    -h|--help) sed -n '2,53p' "$0"; exit 0 ;;
    *) echo "control_loop: unknown flag $1" >&2; exit 2 ;;
  esac
done
for m in ${MODELS//,/ }; do
  case "$m" in m0|default) ;; *) echo "control_loop: --models takes m0 and/or default, not $m" >&2; exit 2 ;; esac
done
case "$SPLIT" in validation|test) ;; *) echo "control_loop: --split is validation or test" >&2; exit 2 ;; esac
case "$DETAIL" in reference|fast) ;; *) echo "control_loop: --render_detail is reference or fast" >&2; exit 2 ;; esac
case "$PHASE" in models|loop|outcome|eval|all|learn) ;; *) echo "control_loop: --phase is models, loop, outcome, eval, all or learn" >&2; exit 2 ;; esac
# The planner setting chosen per task on the dense reward's validation seeds
# (docs/CONTROL.md): the cheapest that reaches 80 % there - MPPI's defaults
# (32 x 12 candidate steps per replan) - and for peg_insert, where MPPI
# solves none, CEM (2 x 64 x 20).
if [ -z "$PLANNER" ]; then
  case "$TASK" in
    peg_insert) PLANNER="--method cem --iterations 2 --candidates 64 --elites 12 --horizon 20 --keep_elites 6 --init_std 0.5 --smoothing 0.8 --execute best" ;;
    *) PLANNER="--method mppi" ;;
  esac
fi
TRAIN_FLAGS=()
if [ "$REDUCED" = 1 ]; then
  # Checks the pipeline, not the reward: tiny data, a few training steps, a
  # small network, one camera, short episodes and a small planner.
  N_EXPERT=4; N_SUBOPT=2; STEPS=20; EPISODES=2; LOOP_EPISODES=2
  TRAIN_FLAGS=(--cameras front)
  PLANNER="--candidates 4 --elites 2 --horizon 4 --replan_every 4 --max_steps 12"
  GEN_FLAGS=(--cameras front --max_steps 12)
  LEARN_REWARDS=dense,m0; LEARN_SEEDS=0; LEARN_STEPS=40
  LEARN_FLAGS=(--random_steps 12 --eval_every 20 --eval_episodes 1 --max_steps 12 --hidden 16 --batch 8)
else
  GEN_FLAGS=()
fi
BIN=${BUILD_DIR:-build}
SIM=$BIN/sim/reds-sim
SERVER=$BIN/server/reds-server
CLIENT=$BIN/client/reds-client
CONTROL=$BIN/client/reds-control
for b in "$SIM" "$SERVER" "$CLIENT" "$CONTROL"; do
  [ -x "$b" ] || { echo "control_loop: $b missing: build first (scripts/build.sh)" >&2; exit 1; }
done
# Seeds (disjoint from the experiment runner's replicate-0 roles, which end
# below 70001): validation 70001.., test 80001.., the loop's rollouts
# 75001.. (round k: 75001 + 1000 (k - 1)).
case "$SPLIT" in validation) FIRST=70001 ;; test) FIRST=80001 ;; esac
SEEDS="$FIRST-$((FIRST + EPISODES - 1))"
mkdir -p "$OUT/local" "$OUT/models" "$OUT/data"
# One render detail per campaign folder: its models saw those frames.
if [ -f "$OUT/render_detail" ]; then
  kept_detail=$(cat "$OUT/render_detail")
  if [ "$kept_detail" != "$DETAIL" ]; then
    echo "control_loop: $OUT renders at detail $kept_detail, not $DETAIL (use another --out)" >&2; exit 2
  fi
else
  echo "$DETAIL" > "$OUT/render_detail"
fi
GEN_FLAGS+=(--render_detail "$DETAIL")
LOG=$OUT/log.txt
PORT=${PORT:-$((20000 + RANDOM % 20000))}
say() { echo "== $(date +%H:%M:%S) $*" | tee -a "$LOG"; }

$SERVER --repository "$OUT/models" --data_root "$OUT/data" --address "127.0.0.1:$PORT" \
  --metrics_address "" --version_policy all --train_threads "${TRAIN_THREADS:-2}" >> "$OUT/server.log" 2>&1 &
SERVER_PID=$!
trap 'kill $SERVER_PID 2>/dev/null || true; wait $SERVER_PID 2>/dev/null || true' EXIT
cli() { $CLIENT --server "127.0.0.1:$PORT" --deadline_ms 120000 "$@"; }
for _ in $(seq 1 100); do cli jobs > /dev/null 2>&1 && break; sleep 0.2; done
cli jobs > /dev/null || { echo "control_loop: the server did not come up ($OUT/server.log)" >&2; exit 1; }

have_dataset() { cli datasets 2>/dev/null | awk '{print $1}' | grep -qx "$1"; }
upload() {  # upload LOCAL_DIR DATASET
  have_dataset "$2" || cli upload --data "$1" --dataset "$2" >> "$LOG"
}
version_count() {  # READY versions of MODEL
  ls -d "$OUT/models/$1"/[0-9]* 2>/dev/null | wc -l
}
train() {  # train MODEL WANT_VERSION DATASETS [extra flags]: trains unless that version exists
  local model=$1 want=$2 datasets=$3; shift 3
  if [ "$(version_count "$model")" -ge "$want" ]; then return 0; fi
  # A job the server resumed after a restart (the script was stopped while it
  # ran) is watched, not submitted a second time.
  local pending
  pending=$(cli jobs | awk -v m="$model" '$3 == "QUEUED" || $3 == "RUNNING" { if ($5 == m) { print $1; exit } }')
  if [ -n "$pending" ]; then
    say "Train RPC: $model version $want: watching $pending (resumed by the server)"
    cli watch --job "$pending" | tail -n 2 | tee -a "$LOG"
  else
    say "Train RPC: $model version $want on $datasets ($STEPS steps)"
    cli train --model "$model" --datasets "$datasets" --steps "$STEPS" "${TRAIN_FLAGS[@]}" "$@" | tail -n 3 | tee -a "$LOG"
  fi
  for _ in $(seq 1 100); do [ "$(version_count "$model")" -ge "$want" ] && return 0; sleep 0.2; done
  echo "control_loop: $model version $want did not appear" >&2; exit 1
}
plan() {  # plan REWARD SEEDS SPLIT [extra reds-control flags]
  local reward=$1 seeds=$2 split=$3; shift 3
  # shellcheck disable=SC2086  # PLANNER is a list of flags
  $CONTROL plan --server "127.0.0.1:$PORT" --task "$TASK" --reward "$reward" --seeds "$seeds" \
    --split "$split" --out "$OUT/campaign" --render_detail "$DETAIL" $PLANNER "$@" 2>&1 | grep -v "^I20" | tee -a "$LOG"
}

baseline() {  # trains the model of a reward (M0, the default, a baseline) the first time it is asked for
  case "$1" in
    m0) train "$TASK" 1 experts ;;                         # M0: experts alone
    default) train "$TASK-labelled" 1 experts,failures ;;  # experts + labelled failures
    # ORIL-style discriminator: experts against the labelled failure phases
    # (the default model's data); Rank2Reward-style: the ranking of expert
    # frames and a discriminator of experts against every rollout frame (the
    # same data, its failure labels unused); Rank2Reward's ranking term
    # alone: experts alone (the M0 protocol). docs/TRAINING.md "Methods".
    oril) train "$TASK-oril" 1 experts,failures --method discriminator ;;
    rank2reward) train "$TASK-rank2reward" 1 experts,failures --method rank2reward ;;
    ranking) train "$TASK-ranking" 1 experts --method ranking ;;
  esac
}

if [ "$PHASE" = models ] || [ "$PHASE" = all ] || [ "$PHASE" = loop ]; then
  if [ ! -f "$OUT/local/experts/manifest.json" ]; then
    say "data: $N_EXPERT expert + $N_SUBOPT suboptimal $TASK episodes"
    $SIM generate --task "$TASK" --policy expert --seed 1 --episodes "$N_EXPERT" \
      --out "$OUT/local/experts" "${GEN_FLAGS[@]}" >> "$LOG" 2>&1
    $SIM generate --task "$TASK" --policy suboptimal --seed 10001 --episodes "$N_SUBOPT" \
      --out "$OUT/local/failures" "${GEN_FLAGS[@]}" >> "$LOG" 2>&1
  fi
  upload "$OUT/local/experts" experts
  upload "$OUT/local/failures" failures
  for m in ${MODELS//,/ }; do baseline "$m"; done  # M0 and/or today's default
fi

if [ "$PHASE" = loop ] || [ "$PHASE" = all ]; then
  for k in 1 2; do
    prev=$k  # M(k-1) is version k
    first=$((75001 + 1000 * (k - 1)))
    rollouts=$OUT/local/rollouts_r$k
    if [ "$(version_count "$TASK")" -ge $((k + 1)) ]; then continue; fi
    say "round $k: the planner acts with M$((k - 1)) (version $prev) on seeds $first.."
    plan "served:$TASK@$prev" "$first-$((first + LOOP_EPISODES - 1))" "loop$k" --rollouts "$rollouts"
    upload "$rollouts" "rollouts_r$k"
    if ! have_dataset "rollouts_r${k}_relabelled"; then
      say "round $k: Relabel RPC with M$((k - 1))"
      cli relabel --model "$TASK" --version "$prev" --dataset "rollouts_r$k" \
        --output_dataset "rollouts_r${k}_relabelled" | tail -n 2 | tee -a "$LOG"
    fi
    train "$TASK" $((k + 1)) "experts,rollouts_r${k}_relabelled" --base_version "$prev"
  done
fi

if [ "$PHASE" = outcome ]; then
  # M2o: what a relabel that knows the rollouts' outcomes makes of round 2.
  [ "$(version_count "$TASK")" -ge 3 ] && have_dataset rollouts_r2 \
    || { echo "control_loop: --phase outcome needs the loop's two rounds (--phase loop)" >&2; exit 1; }
  if [ "$(version_count "$TASK")" -lt 4 ]; then
    out_ds="rollouts_r2_relabelled_${OUTCOME_RULE//[^A-Za-z0-9]/_}"
    if ! have_dataset "$out_ds"; then
      say "round 2 again: Relabel RPC with M1, failure rule $OUTCOME_RULE"
      cli relabel --model "$TASK" --version 2 --dataset rollouts_r2 --failure_rule "$OUTCOME_RULE" \
        --output_dataset "$out_ds" | tail -n 2 | tee -a "$LOG"
    fi
    train "$TASK" 4 "experts,$out_ds" --base_version 2
  fi
fi

penalty_of() {  # the reds-control flags of --confidence_penalty for a reward spec
  case "$1" in served:*) [ -z "$PENALTY" ] || echo "--confidence_penalty $PENALTY" ;; esac
}

spec_of() {  # the reds-control --reward of a reward's short name
  case "$1" in
    m0) echo "served:$TASK@1" ;;
    m1) echo "served:$TASK@2" ;;
    m2) echo "served:$TASK@3" ;;
    m2o) echo "served:$TASK@4" ;;
    oril) echo "served:$TASK-oril@1" ;;
    ranking) echo "served:$TASK-ranking@1" ;;
    rank2reward) echo "served:$TASK-rank2reward@1" ;;
    default) echo "served:$TASK-labelled@1" ;;
    dense|sparse) echo "$1" ;;
    *) echo "control_loop: unknown reward $1" >&2; return 2 ;;
  esac
}

if [ "$PHASE" = eval ] || [ "$PHASE" = all ]; then
  for r in ${REWARDS//,/ }; do
    spec=$(spec_of "$r")
    baseline "$r"
    say "$SPLIT seeds $SEEDS: planner on $r ($spec) $(penalty_of "$spec")"
    ref=(--expert_reference)
    case "$r" in dense|sparse) ref=() ;; esac
    # shellcheck disable=SC2046  # penalty_of is zero or two words
    plan "$spec" "$SEEDS" "$SPLIT" "${ref[@]}" $(penalty_of "$spec") --videos failed --quiet
  done
  $CONTROL summary --in "$OUT/campaign" > /dev/null
  say "summary: $OUT/campaign/summary.md"
fi

if [ "$PHASE" = learn ]; then
  for r in ${LEARN_REWARDS//,/ }; do
    spec=$(spec_of "$r")
    baseline "$r"
    for seed in ${LEARN_SEEDS//,/ }; do
      say "learner: SAC on $r ($spec) $(penalty_of "$spec"), training seed $seed, $LEARN_STEPS steps"
      # shellcheck disable=SC2046  # penalty_of is zero or two words
      $CONTROL learn --server "127.0.0.1:$PORT" --task "$TASK" --reward "$spec" $(penalty_of "$spec") \
        --total_steps "$LEARN_STEPS" --train_seed "$seed" --out "$OUT/campaign" --quiet --render_detail "$DETAIL" \
        "${LEARN_FLAGS[@]}" 2>&1 | grep -v "^I20" | tee -a "$LOG"
    done
  done
  $CONTROL summary --in "$OUT/campaign" > /dev/null
  say "summary: $OUT/campaign/summary.md"
fi
