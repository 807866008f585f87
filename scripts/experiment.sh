#!/usr/bin/env bash
# The experiment runner: for each task and replicate it generates MuJoCo data
# (training, validation and test seeds disjoint, asserted), trains a model,
# evaluates it (EPIC against three ground truths, precision, failure
# detection; argmax and monotonic cursor), optionally runs the iterative
# relabel loop and the visual-variant test, and writes markdown tables plus
# the reward plots of one expert and one failed test episode per task.
#
#   scripts/experiment.sh --tasks push,peg_insert --split validation   # choose settings here
#   scripts/experiment.sh --tasks push,peg_insert --split test         # then report once
#
# Flags (defaults in brackets):
#   --tasks LIST        comma-separated tasks of --suite [drawer_open,push,peg_insert,door_open;
#                       with --suite metaworld: push,door-open,peg-insert-side,sweep-into]
#   --suite S           where the episodes come from: "mujoco" (the project's suite, reds-sim,
#                       cameras front,wrist) or "metaworld" (Meta-World's scripted experts and
#                       perturbed rollouts, python -m reds_metaworld in .venv-metaworld,
#                       scripts/install-deps.sh --metaworld; corner camera, 64 x 64, action
#                       repeat 2, MW_MAX_STEPS steps [250]; training and loop rollouts perturbed
#                       with MW_TRAIN_MODES [noise,stop,back] at MW_TRAIN_NOISE [0.5,0.75],
#                       evaluation rollouts with MW_EVAL_MODES
#                       [stop_retreat,wrong_target,random,noise] at MW_EVAL_NOISE [1.0], so that
#                       every evaluated failure is of a kind or level no training rollout has;
#                       docs/METAWORLD.md) [mujoco]
#   --render_detail D   the suite's frames: "reference" (every measured model's) or "fast"
#                       (coarser tessellation, about half the render time; docs/SIM.md,
#                       "Render detail"); --suite mujoco only [reference]
#   --row_prefix TEXT   put TEXT before the name of every row this call records (model
#                       and relabelling rows), so that a campaign can merge calls whose rows
#                       would share a name, e.g. "paper's protocol: " [none]
#   --replicates N      replicates per task, each with its own seeds [1]
#   --first_replicate R the first replicate's number (seed block R; rows say R) [0]: a
#                       campaign can run replicates in separate calls and merge their
#                       rows.jsonl files for --tables_only
#   --split S           evaluate on "validation" or "test" seeds [test]
#   --expert N --suboptimal N   training episodes [30, 10]
#   --eval N            evaluation episodes per policy [8]
#   --steps N           training steps [3000]; --cameras LIST [front,wrist]
#   --train_flags "..." extra `reds train` flags (e.g. "--failure_reward honest")
#   --m1_flags "..."    extra `reds train` flags of the relabel rounds' fine-tunes only
#                       (M1, M2, ...; after --train_flags; e.g. "--failure_contrastive off")
#   --loop N            relabel loop: N unlabelled rollouts, M0 -> M1 [0 = off]
#   --rounds N          relabel rounds with --loop [1]: round k >= 2 generates N fresh
#                       rollouts, relabels them with M<k-1> (the REDS M1 of round 1) and
#                       fine-tunes M<k> from it on M<k-1>'s training data plus them:
#                       rows "M2", ..., relabelling rows "relabelled by M1", ...
#   --relabel_keep LIST what M1 keeps of the relabelled rollouts, one M1 per entry:
#                       all (REDS), failures (only detected failure phases), none (the
#                       control: M0 fine-tuned as long without rollouts) [all]
#   --onsets LIST       also, for each failure onset O of LIST (run_start, peak, auto;
#                       docs/TRAINING.md "Where a failure is dated"), M0 recalibrated with
#                       --failure_onset O: row "M0 (onset O)"; with --loop, its relabelling
#                       of the rollouts and an M1 fine-tuned on them (calibrated with O):
#                       row "M1 (onset O)" [none]
#   --variants          also train and test on data with every visual variant
#   --methods LIST      also train these baselines / ablations (`reds train --method`,
#                       docs/TRAINING.md "Methods") on the same data, one row and one
#                       expert / failed plot pair each, plus one plot of every method's
#                       curve over the expert and over the failed episode
#                       (<task>_r<R>_methods_{expert,failed}.png), e.g. discriminator,ranking [none]
#   --joint             also train ONE model on the training episodes of every task of
#                       --tasks (those of the single-task models) and evaluate it
#                       on each task's evaluation episodes: rows "one model, N tasks"
#   --held_out LIST     for each task T of LIST (also in --tasks), also train one model on
#                       the other tasks' training episodes only and evaluate it on T's
#                       evaluation episodes, scored from T's instructions alone: rows
#                       "unseen: trained without T"
#   --joint_steps N     training steps of the --joint and --held_out models [--steps]
#   --skip_m0           do not train the single-task M0s: the call makes its data sets and
#                       trains only what else it names (--methods, --joint, --held_out), so
#                       that a campaign can run each training as a call of its own and
#                       merge the rows (scripts/campaign.sh); not with --loop, --onsets,
#                       --variants (they start from M0)
#   --reduced           a tiny run for CI: 4 + 2 training (4 + 0 with --suboptimal 0) and 2 + 2 evaluation episodes,
#                       30 steps (STEPS_REDUCED), a loop of 2 rollouts, a small network
#                       (NET_REDUCED="--embed_dim 64 --conv_channels 8,16,16,16", a third
#                       of the quick preset's step time): it checks the runner, not the model
#   --out DIR           [experiment-out]
#   --data_cache DIR    keep every generated data set in DIR too, keyed by its task, its
#                       generation specs and the reds-sim binary, and copy it from there
#                       when another call asks for the same one (the suite is
#                       deterministic in its seeds, so this changes no number;
#                       scripts/campaign.sh shares one between its units). Not part of
#                       the flags --resume checks [none]
#   --resume            continue a run of DIR that was stopped part way, with the same
#                       flags (checked against DIR/flags): data sets, models and
#                       evaluations finished before the stop are kept (a ".done" file
#                       beside each), a training stopped part way continues from its
#                       last checkpoint (every CHECKPOINT_EVERY=250 steps), the rest is
#                       made again; rows are re-recorded
#                       from the kept evaluations, so the tables are those of one run
#   --tables_only       only (re)write DIR/results.md from DIR/rows.jsonl,
#                       DIR/relabel.jsonl and DIR/confidence.jsonl (e.g. after merging
#                       the rows of several runs, or after a run stopped part way:
#                       every model's row and the relabelling's are written as soon
#                       as they are measured)
#   --tables_header FILE with --tables_only: FILE's markdown opens DIR/results.md
#                       instead of the default title (e.g. where merged rows came from)
# Output: DIR/results.md (tables), DIR/<task>/r<R>/... (data, models, eval JSON,
# plots), DIR/log.txt. Needs the build (scripts/build.sh) and jq.
set -euo pipefail
cd "$(dirname "$0")/.."
TASKS=""
SUITE=mujoco
RENDER_DETAIL=reference
ROW_PREFIX=""
REPLICATES=1
FIRST_REPLICATE=0
SPLIT=test
N_EXPERT=30
N_SUBOPT=10
N_EVAL=8
STEPS=3000
CHECKPOINT_EVERY=${CHECKPOINT_EVERY:-250}  # steps between a training's checkpoints
CAMERAS=""
TRAIN_FLAGS=""
M1_FLAGS=""
LOOP=0
ROUNDS=1
RELABEL_KEEP=all
VARIANTS=0
ONSETS=""
METHODS=""
JOINT=0
HELD_OUT=""
JOINT_STEPS=""
SKIP_M0=0
OUT=experiment-out
REDUCED=0
NET_FLAGS=""  # network flags of every training (--reduced: a small one)
TABLES_ONLY=0
TABLES_HEADER=""
RESUME=0
DATA_CACHE=""
SIM_SUM=""  # with --data_cache: the checksum of the reds-sim binary
KEPT_ARGS=()  # the flags of the run, without --resume and --data_cache (DIR/flags)
skip_next=0
for arg in "$@"; do
  if [ "$skip_next" = 1 ]; then skip_next=0; continue; fi
  case "$arg" in
    --resume) ;;
    --data_cache) skip_next=1 ;;
    *) KEPT_ARGS+=("$arg") ;;
  esac
done
while [ $# -gt 0 ]; do
  case "$1" in
    --tasks) TASKS=$2; shift 2 ;;
    --suite) SUITE=$2; shift 2 ;;
    --row_prefix) ROW_PREFIX=$2; shift 2 ;;
    --replicates) REPLICATES=$2; shift 2 ;;
    --first_replicate) FIRST_REPLICATE=$2; shift 2 ;;
    --split) SPLIT=$2; shift 2 ;;
    --expert) N_EXPERT=$2; shift 2 ;;
    --suboptimal) N_SUBOPT=$2; shift 2 ;;
    --eval) N_EVAL=$2; shift 2 ;;
    --steps) STEPS=$2; shift 2 ;;
    --render_detail) RENDER_DETAIL=$2; shift 2 ;;
    --cameras) CAMERAS=$2; shift 2 ;;
    --train_flags) TRAIN_FLAGS=$2; shift 2 ;;
    --m1_flags) M1_FLAGS=$2; shift 2 ;;
    --loop) LOOP=$2; shift 2 ;;
    --rounds) ROUNDS=$2; shift 2 ;;
    --relabel_keep) RELABEL_KEEP=$2; shift 2 ;;
    --variants) VARIANTS=1; shift ;;
    --onsets) ONSETS=$2; shift 2 ;;
    --methods) METHODS=$2; shift 2 ;;
    --joint) JOINT=1; shift ;;
    --held_out) HELD_OUT=$2; shift 2 ;;
    --joint_steps) JOINT_STEPS=$2; shift 2 ;;
    --skip_m0) SKIP_M0=1; shift ;;
    --reduced) REDUCED=1; shift ;;
    --tables_only) TABLES_ONLY=1; shift ;;
    --tables_header) TABLES_HEADER=$2; shift 2 ;;
    --resume) RESUME=1; shift ;;
    --out) OUT=$2; shift 2 ;;
    --data_cache) DATA_CACHE=$2; shift 2 ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "experiment: unknown flag $1" >&2; exit 2 ;;
  esac
done
[ -z "$TABLES_HEADER" ] || [ "$TABLES_ONLY" = 1 ] || { echo "experiment: --tables_header goes with --tables_only" >&2; exit 2; }
case "$SPLIT" in validation|test) ;; *) echo "experiment: --split must be validation or test" >&2; exit 2 ;; esac
case "$RENDER_DETAIL" in reference|fast) ;; *) echo "experiment: --render_detail must be reference or fast" >&2; exit 2 ;; esac
[ "$RENDER_DETAIL" = reference ] || [ "$SUITE" = mujoco ] || { echo "experiment: --render_detail is the project's suite's (not --suite $SUITE)" >&2; exit 2; }
case "$SUITE" in
  mujoco) TASKS=${TASKS:-drawer_open,push,peg_insert,door_open}; CAMERAS=${CAMERAS:-front,wrist} ;;
  metaworld)
    TASKS=${TASKS:-push,door-open,peg-insert-side,sweep-into}; CAMERAS=${CAMERAS:-corner}
    [ "$VARIANTS" = 0 ] || { echo "experiment: --variants is the project's suite's (not --suite metaworld)" >&2; exit 2; }
    ;;
  *) echo "experiment: --suite must be mujoco or metaworld" >&2; exit 2 ;;
esac
if [ "$REDUCED" = 1 ]; then
  N_EXPERT=4; [ "$N_SUBOPT" = 0 ] || N_SUBOPT=2; N_EVAL=2; STEPS=${STEPS_REDUCED:-30}; JOINT_STEPS=""
  CHECKPOINT_EVERY=${CHECKPOINT_EVERY_REDUCED:-10}  # so that CI's run writes and removes some
  NET_FLAGS=${NET_REDUCED:---embed_dim 64 --conv_channels 8,16,16,16}
  [ "$LOOP" = 0 ] || LOOP=2
fi
JOINT_STEPS=${JOINT_STEPS:-$STEPS}
[[ "$ROUNDS" =~ ^[1-9][0-9]*$ ]] || { echo "experiment: --rounds must be a positive integer" >&2; exit 2; }
[[ "$REPLICATES" =~ ^[1-9][0-9]*$ ]] || { echo "experiment: --replicates must be a positive integer" >&2; exit 2; }
[[ "$FIRST_REPLICATE" =~ ^(0|[1-9][0-9]?)$ ]] || { echo "experiment: --first_replicate must be 0-99" >&2; exit 2; }
if [ "$ROUNDS" -gt 1 ] && { [ "$LOOP" = 0 ] || [[ ",$RELABEL_KEEP," != *",all,"* ]]; }; then
  echo "experiment: --rounds > 1 needs --loop and \"all\" in --relabel_keep (the REDS M1)" >&2; exit 2
fi
IFS=, read -r -a TASK_LIST <<<"$TASKS"
IFS=, read -r -a HELD_OUT_LIST <<<"$HELD_OUT"
IFS=, read -r -a ONSET_CHECK <<<"$ONSETS"
for onset in "${ONSET_CHECK[@]}"; do
  case "$onset" in
    run_start|peak|auto) ;;
    *) echo "experiment: --onsets takes run_start, peak or auto, not $onset" >&2; exit 2 ;;
  esac
done
if [ "$SKIP_M0" = 1 ] && { [ "$LOOP" != 0 ] || [ -n "$ONSETS" ] || [ "$VARIANTS" = 1 ]; }; then
  echo "experiment: --skip_m0 does not go with --loop, --onsets or --variants (they start from M0)" >&2; exit 2
fi
for held in "${HELD_OUT_LIST[@]}"; do
  [[ ",$TASKS," == *",$held,"* ]] || { echo "experiment: --held_out task $held is not in --tasks" >&2; exit 2; }
done
if { [ "$JOINT" = 1 ] || [ -n "$HELD_OUT" ]; } && [ "${#TASK_LIST[@]}" -lt 2 ]; then
  echo "experiment: --joint and --held_out need at least two --tasks" >&2; exit 2
fi
BIN=${BUILD_DIR:-build}
REDS=$BIN/model/reds
SIM=$BIN/sim/reds-sim
command -v jq >/dev/null || { echo "experiment: jq is missing (scripts/install-deps.sh)" >&2; exit 1; }
[ -x "$REDS" ] && [ -x "$SIM" ] || { echo "experiment: build first (scripts/build.sh)" >&2; exit 1; }
# The project's source tree (scripts/campaign.sh runs a copy of this script
# from elsewhere and says where the tree is).
SRC=${REDS_SOURCE_DIR:-.}
MW_PYTHON=${MW_PYTHON:-$SRC/.venv-metaworld/bin/python}
if [ "$SUITE" = metaworld ] && [ "$TABLES_ONLY" = 0 ] && [ ! -x "$MW_PYTHON" ]; then
  echo "experiment: --suite metaworld needs $MW_PYTHON (scripts/install-deps.sh --metaworld)" >&2; exit 1
fi
MW_MAX_STEPS=${MW_MAX_STEPS:-250}
MW_TRAIN_MODES=${MW_TRAIN_MODES:-noise,stop,back}
MW_TRAIN_NOISE=${MW_TRAIN_NOISE:-0.5,0.75}
MW_EVAL_MODES=${MW_EVAL_MODES:-stop_retreat,wrong_target,random,noise}
MW_EVAL_NOISE=${MW_EVAL_NOISE:-1.0}
EVAL_SUBOPT=suboptimal  # the policy of the evaluation rollouts (gen)
[ "$SUITE" = mujoco ] || EVAL_SUBOPT=suboptimal_eval
mkdir -p "$OUT"
LOG=$OUT/log.txt
START=$(date +%s)
# stage TEXT: a header line in the console and the log, with the call's time so far.
stage() {
  local s=$(( $(date +%s) - START ))
  printf '== %s  [%d:%02d:%02d]\n' "$1" $((s / 3600)) $((s % 3600 / 60)) $((s % 60)) | tee -a "$LOG"
}
ROWS=$OUT/rows.jsonl
if [ "$TABLES_ONLY" = 0 ]; then
if [ "$RESUME" = 1 ] && [ -f "$OUT/flags" ]; then
  if ! printf '%s\n' "${KEPT_ARGS[@]}" | cmp -s - "$OUT/flags"; then
    echo "experiment: --resume needs the flags $OUT was started with: $(tr '\n' ' ' < "$OUT/flags")" >&2
    exit 2
  fi
  echo "== resumed $(date -u '+%Y-%m-%d %H:%M:%S')" >> "$LOG"
else
  RESUME=0  # nothing to resume
  rm -rf "$OUT/flags"
  : > "$LOG"
  printf '%s\n' "${KEPT_ARGS[@]}" > "$OUT/flags"
fi

# Resuming: a step's output PATH counts as made when PATH.done exists (written
# once the step has finished; it may hold the step's seconds).
resumed() { [ "$RESUME" = 1 ] && [ -f "$1.done" ]; }
finish() { echo "${2:-}" > "$1.done"; }
# An evaluation JSON is kept when non-empty (reds eval writes it atomically).
kept_json() { [ "$RESUME" = 1 ] && [ -s "$1" ]; }

# Seeds: replicate r uses the block [100000 r, 100000 (r + 1)); inside it each
# role has its own range. Ranges must not overlap (checked below).
declare -A FIRST
role_seed() {  # role_seed REPLICATE ROLE
  local base=$((100000 * $1 + 1))
  case "$2" in
    train_expert) echo $((base)) ;;
    train_subopt) echo $((base + 10000)) ;;
    val_expert) echo $((base + 20000)) ;;
    val_subopt) echo $((base + 30000)) ;;
    test_expert) echo $((base + 40000)) ;;
    test_subopt) echo $((base + 50000)) ;;
    loop_rollouts) echo $((base + 60000)) ;;
  esac
}
check_disjoint() {  # every (start, count) pair of a replicate is disjoint from the others
  local r=$1; shift
  local ranges=()
  for role in train_expert:$N_EXPERT train_subopt:$N_SUBOPT val_expert:$N_EVAL val_subopt:$N_EVAL \
              test_expert:$N_EVAL test_subopt:$N_EVAL loop_rollouts:$((LOOP * ROUNDS)); do
    local name=${role%%:*} count=${role##*:}
    ranges+=("$(role_seed "$r" "$name") $count $name")
  done
  for a in "${ranges[@]}"; do
    for b in "${ranges[@]}"; do
      read -r sa ca na <<<"$a"; read -r sb cb nb <<<"$b"
      [ "$na" = "$nb" ] && continue
      if [ "$ca" -gt 0 ] && [ "$cb" -gt 0 ] && [ "$sa" -lt $((sb + cb)) ] && [ "$sb" -lt $((sa + ca)) ]; then
        echo "experiment: seed ranges $na and $nb overlap" >&2; exit 1
      fi
    done
  done
}

# gen TASK POLICY SEED COUNT DIR [extra flags]; with --suite metaworld POLICY
# "suboptimal" is a training (or loop) rollout and "suboptimal_eval" an
# evaluation one (the suite's suboptimal episodes are drawn alike for both).
gen() {
  [ "$4" -gt 0 ] || return 0
  if [ "$SUITE" = metaworld ]; then
    local perturb=()
    case "$2" in
      suboptimal) perturb=(--modes "$MW_TRAIN_MODES" --noise_levels "$MW_TRAIN_NOISE") ;;
      suboptimal_eval) perturb=(--modes "$MW_EVAL_MODES" --noise_levels "$MW_EVAL_NOISE") ;;
    esac
    local policy=${2%_eval}
    "$MW_PYTHON" -m reds_metaworld generate --task "$1" --policy "$policy" \
      --seed "$3" --episodes "$4" --out "$5" --cameras "$CAMERAS" --max_steps "$MW_MAX_STEPS" \
      "${perturb[@]}" "${@:6}" >>"$LOG" 2>&1
    return
  fi
  $SIM generate --task "$1" --policy "${2%_eval}" --seed "$3" --episodes "$4" --out "$5" \
    --cameras front,wrist --render_detail "$RENDER_DETAIL" "${@:6}" >>"$LOG" 2>&1
}

# eval_json MODEL DATA OUT.json [--monotonic] (with --resume a kept OUT.json stays)
eval_json() {
  kept_json "$3" && return 0
  $REDS eval --model "$1" --data "$2" --json "$3" "${@:4}" >>"$LOG" 2>&1
}

train() {  # train DATA OUT [extra flags]; TRAIN_STEPS overrides --steps
  # shellcheck disable=SC2086
  $REDS train --data "$1" --out "$2" --preset quick --steps "${TRAIN_STEPS:-$STEPS}" --cameras "$CAMERAS" \
    --log_every 500 $NET_FLAGS $TRAIN_FLAGS "${@:3}" >>"$LOG" 2>&1
}

# evaluate TASK R VARIANT MODEL DATA NAME [SECONDS]: argmax and monotonic
# evaluation of MODEL on DATA, recorded as one row.
evaluate() {
  eval_json "$4" "$5" "$(dirname "$4")/$6.json"
  eval_json "$4" "$5" "$(dirname "$4")/$6_mono.json" --monotonic
  record "$1" "$2" "$3" "$(dirname "$4")/$6.json" "$(dirname "$4")/$6_mono.json" "${7:-0}"
}

# recover_checkpoint DIR: a stop while the trainer replaced its checkpoint can
# leave the last complete one moved aside as DIR.old-* with no DIR; put the
# newest of them back (what `reds train --resume` would do) so that it is
# continued rather than removed below.
recover_checkpoint() {
  [ -e "$1" ] && return 0
  local newest
  newest=$(ls -dt "$1".old-*/ 2>/dev/null | while read -r d; do
             [ -f "$d/checkpoint.json" ] && { echo "${d%/}"; break; }; done || true)
  [ -n "$newest" ] || return 0
  mv "$newest" "$1"
  echo "   (put back $newest as $1: the stop came while it was being replaced)" >>"$LOG"
}

# train_once DATA MODEL [train flags]: trains MODEL on DATA (removing the
# evaluations MODEL.json and MODEL_mono.json of an earlier one) unless --resume
# keeps it; sets SECS to its training seconds.
train_once() {
  if resumed "$2"; then
    SECS=$(cat "$2.done")
    echo "   (kept from before the stop: $2, trained in $SECS s)" >>"$LOG"
    return 0
  fi
  rm -rf "$2" "$2.json" "$2_mono.json"
  # Every training writes a checkpoint every CHECKPOINT_EVERY steps
  # (`reds train --checkpoint_every`, removed once the model is written);
  # --resume continues a training that was stopped part way from its last
  # one, to the weights the uninterrupted run would have had.
  local t0 before=0
  [ "$RESUME" = 1 ] && recover_checkpoint "$2.checkpoint"
  if [ "$RESUME" = 1 ] && [ -f "$2.checkpoint/checkpoint.json" ]; then
    before=$(jq '.seconds | floor' "$2.checkpoint/checkpoint.json")
    echo "   (continuing $2 from its checkpoint at step $(jq .step "$2.checkpoint/checkpoint.json"))" >>"$LOG"
  else
    rm -rf "$2.checkpoint" "$2.checkpoint".old-*
  fi
  t0=$(date +%s)
  train "$1" "$2" --checkpoint_every "$CHECKPOINT_EVERY" --resume "${@:3}"
  SECS=$(( $(date +%s) - t0 + before ))
  finish "$2" "$SECS"
}

# train_and_evaluate TASK R VARIANT TRAIN_DATA MODEL EVAL_DATA [train flags]
train_and_evaluate() {
  train_once "$4" "$5" "${@:7}"
  evaluate "$1" "$2" "$3" "$5" "$6" "$(basename "$5")" "$SECS"
}

# relabel_into WHO MODEL ROLLOUTS BASE_TRAIN OUT_TRAIN JSON NEXT_MODEL: MODEL's
# relabelling of ROLLOUTS measured against their true labels (one relabelling
# row, "relabelled by WHO"), then OUT_TRAIN = BASE_TRAIN plus the rollouts
# relabelled (keep all), unless NEXT_MODEL (trained on it) is kept by --resume.
relabel_into() {
  eval_json "$2" "$3" "$6" --monotonic
  jq -c --arg task "$task" --arg r "$r" --arg who "$ROW_PREFIX$1" \
    '{task: $task, replicate: ($r | tonumber), relabeller: $who, relabel: .}' "$6" >> "$OUT/relabel.jsonl"
  resumed "$7" && return 0
  rm -rf "$5"
  cp -r "$4" "$5"
  $REDS relabel --model "$2" --data "$3" --out "$5" --keep all >>"$LOG" 2>&1
}
# gen_set DIR TASK SPEC...: generates the data set DIR unless --resume keeps it;
# each SPEC is "POLICY SEED COUNT [flags]", one gen call into DIR.
gen_set() {
  local set_dir=$1 set_task=$2; shift 2
  resumed "$set_dir" && return 0
  rm -rf "$set_dir"
  local key="" cached=""
  if [ -n "$DATA_CACHE" ]; then
    # The key: the simulator binary too, so that a rebuilt suite makes its sets anew.
    if [ -z "$SIM_SUM" ]; then
      if [ "$SUITE" = metaworld ]; then  # the writer's code, its pinned packages and the episode settings
        SIM_SUM=$(cat "$SRC"/client/python/metaworld/reds_metaworld/*.py "$SRC"/client/python/metaworld/requirements.txt \
                    "$SRC"/client/python/reds_client/dataset.py <(echo "$CAMERAS $MW_MAX_STEPS $MW_TRAIN_MODES $MW_TRAIN_NOISE $MW_EVAL_MODES $MW_EVAL_NOISE") \
                  | sha256sum | cut -c1-16)
      else
        SIM_SUM=$(sha256sum < "$SIM" | cut -c1-16)
      fi
    fi
    # (the suite's keys as before Meta-World came: its cached sets stay valid)
    # (and the reference render detail's keys as before the detail came)
    key=$(printf '%s\n' $([ "$SUITE" = mujoco ] || echo "$SUITE") $([ "$RENDER_DETAIL" = reference ] || echo "render_detail=$RENDER_DETAIL") \
            "$SIM_SUM" "$set_task" "$@" | sha256sum | cut -c1-16)
    cached=$DATA_CACHE/$set_task-$key
    if [ -f "$cached.done" ]; then
      cp -r "$cached" "$set_dir"
      echo "   (data set $set_dir copied from the cache: $cached)" >>"$LOG"
      finish "$set_dir"
      return 0
    fi
  fi
  local spec policy seed count extra
  for spec in "$@"; do
    read -r policy seed count extra <<<"$spec"
    # shellcheck disable=SC2086
    gen "$set_task" "$policy" "$seed" "$count" "$set_dir" $extra
  done
  finish "$set_dir"
  if [ -n "$cached" ]; then  # into the cache: a copy renamed into place, then its marker
    mkdir -p "$DATA_CACHE"
    rm -rf "$cached.tmp.$$"
    cp -r "$set_dir" "$cached.tmp.$$"
    # Another call may have put the same set there first: a folder there is whole.
    mv -T "$cached.tmp.$$" "$cached" 2>/dev/null || rm -rf "$cached.tmp.$$"
    touch "$cached.done"
  fi
}

: > "$ROWS"
rm -f "$OUT/relabel.jsonl" "$OUT/confidence.jsonl"
# ood_record TASK R AGAINST MODEL IN_DATA OUT_DATA: the confidence signal's
# ROC-AUC between IN_DATA's expert frames and every frame of OUT_DATA.
ood_record() {
  local json
  json="$(dirname "$4")/ood_$(echo "$3" | tr ' ' '_').json"
  kept_json "$json" || $REDS eval --model "$4" --data "$5" --ood_data "$6" --json "$json" >>"$LOG" 2>&1
  jq -c --arg task "$1" --arg r "$2" --arg against "$3" \
    '{task: $task, replicate: ($r | tonumber), against: $against, ood: .ood_confidence}' \
    "$json" >> "$OUT/confidence.jsonl"
}
record() {  # record TASK REPLICATE VARIANT EVAL.json MONO.json [SECONDS]
  jq -c --arg task "$1" --arg r "$2" --arg variant "$ROW_PREFIX$3" --argjson seconds "${6:-0}" \
    --slurpfile mono "$5" '{task: $task, replicate: ($r | tonumber), variant: $variant,
      seconds: $seconds, argmax: ., monotonic: $mono[0]}' "$4" >> "$ROWS"
}

for task in "${TASK_LIST[@]}"; do
  for ((r = FIRST_REPLICATE; r < FIRST_REPLICATE + REPLICATES; ++r)); do
    check_disjoint "$r"
    dir=$OUT/$task/r$r
    [ "$RESUME" = 1 ] || rm -rf "$dir"
    mkdir -p "$dir"
    e_seed=$(role_seed "$r" "${SPLIT/validation/val}_expert")
    s_seed=$(role_seed "$r" "${SPLIT/validation/val}_subopt")
    stage "$task r$r: data ($N_EXPERT + $N_SUBOPT training, $N_EVAL + $N_EVAL $SPLIT)"
    gen_set "$dir/train" "$task" "expert $(role_seed "$r" train_expert) $N_EXPERT" \
      "suboptimal $(role_seed "$r" train_subopt) $N_SUBOPT"
    gen_set "$dir/eval" "$task" "expert $e_seed $N_EVAL" "$EVAL_SUBOPT $s_seed $N_EVAL"
    if [ "$SKIP_M0" = 0 ]; then
      stage "$task r$r: training M0 ($STEPS steps, cameras $CAMERAS)"
      train_and_evaluate "$task" "$r" "M0" "$dir/train" "$dir/m0" "$dir/eval"
    fi
    # Reward plots: the first expert and the first failed evaluation episode.
    failed=$(jq -r 'select(.source != "expert" and .failed_from >= 0) | input_filename' \
      "$dir"/eval/ep_*/episode.json | awk 'NR == 1')
    plots() {  # plots MODEL NAME_SUFFIX
      $REDS score --model "$1" --episode "$dir/eval/ep_000000" --csv "$dir/expert$2.csv" \
        --plot "$OUT/${task}_r${r}$2_expert.png" >>"$LOG" 2>&1
      if [ -n "$failed" ]; then
        $REDS score --model "$1" --episode "$(dirname "$failed")" --csv "$dir/failed$2.csv" \
          --plot "$OUT/${task}_r${r}$2_failed.png" >>"$LOG" 2>&1
      fi
    }
    [ "$SKIP_M0" = 1 ] || plots "$dir/m0" ""
    if [ -n "$METHODS" ]; then
      IFS=, read -r -a METHOD_LIST <<<"$METHODS"
      for method in "${METHOD_LIST[@]}"; do
        stage "$task r$r: method $method ($STEPS steps)"
        train_and_evaluate "$task" "$r" "method $method" "$dir/train" "$dir/m_$method" "$dir/eval" \
          --method "$method"
        plots "$dir/m_$method" "_$method"
      done
      # Every method's reward over the same expert and failed episode in one
      # plot each (scaled by each model's range on the expert episode).
      models=""; names=""
      [ "$SKIP_M0" = 1 ] || { models=$dir/m0; names=reds; }
      for method in "${METHOD_LIST[@]}"; do
        models+="${models:+,}$dir/m_$method"; names+="${names:+,}$method"
      done
      $REDS compare --models "$models" --names "$names" --episode "$dir/eval/ep_000000" \
        --plot "$OUT/${task}_r${r}_methods_expert.png" --csv "$dir/methods_expert.csv" >>"$LOG" 2>&1
      if [ -n "$failed" ]; then
        $REDS compare --models "$models" --names "$names" --episode "$(dirname "$failed")" \
          --reference_episode "$dir/eval/ep_000000" --plot "$OUT/${task}_r${r}_methods_failed.png" \
          --csv "$dir/methods_failed.csv" >>"$LOG" 2>&1
      fi
    fi
    if [ "$LOOP" -gt 0 ]; then
      stage "$task r$r: relabel loop ($LOOP unlabelled rollouts)"
      gen_set "$dir/rollouts" "$task" "suboptimal $(role_seed "$r" loop_rollouts) $LOOP"
      # Relabelling quality on the rollouts (their true labels are known to the suite).
      eval_json "$dir/m0" "$dir/rollouts" "$dir/relabel_m0.json" --monotonic
      jq -c --arg task "$task" --arg r "$r" --arg who "${ROW_PREFIX}M0" \
        '{task: $task, replicate: ($r | tonumber), relabeller: $who, relabel: .}' \
        "$dir/relabel_m0.json" >> "$OUT/relabel.jsonl"
      IFS=, read -r -a KEEPS <<<"$RELABEL_KEEP"
      for keep in "${KEEPS[@]}"; do
        # "all" keeps the historical names (m1, variant M1).
        suffix=""; variant="M1"
        [ "$keep" = all ] || { suffix="_$keep"; variant="M1 ($keep only)"; }
        # "none": the control, M0 fine-tuned as long on its own data, no rollouts.
        [ "$keep" = none ] && variant="M1 (control: no rollouts)"
        if ! resumed "$dir/m1$suffix"; then
          rm -rf "$dir/train_m1$suffix"
          cp -r "$dir/train" "$dir/train_m1$suffix"
          if [ "$keep" != none ]; then
            $REDS relabel --model "$dir/m0" --data "$dir/rollouts" --out "$dir/train_m1$suffix" \
              --keep "$keep" >>"$LOG" 2>&1
          fi
        fi
        # shellcheck disable=SC2086
        train_and_evaluate "$task" "$r" "$variant" "$dir/train_m1$suffix" "$dir/m1$suffix" "$dir/eval" \
          --init_model "$dir/m0" $M1_FLAGS
      done
      # Further rounds: fresh rollouts (the next seeds of the loop range),
      # relabelled by the previous round's model, added to its training data.
      for ((k = 2; k <= ROUNDS; ++k)); do
        prev=$((k - 1))
        stage "$task r$r: relabel round $k ($LOOP fresh rollouts relabelled by M$prev)"
        gen_set "$dir/rollouts$k" "$task" "suboptimal $(( $(role_seed "$r" loop_rollouts) + (k - 1) * LOOP )) $LOOP"
        relabel_into "M$prev" "$dir/m$prev" "$dir/rollouts$k" "$dir/train_m$prev" "$dir/train_m$k" \
          "$dir/relabel_m$prev.json" "$dir/m$k"
        # shellcheck disable=SC2086
        train_and_evaluate "$task" "$r" "M$k" "$dir/train_m$k" "$dir/m$k" "$dir/eval" \
          --init_model "$dir/m$prev" $M1_FLAGS
      done
    fi
    if [ -n "$ONSETS" ]; then
      IFS=, read -r -a ONSET_LIST <<<"$ONSETS"
      for onset in "${ONSET_LIST[@]}"; do
        stage "$task r$r: M0 recalibrated with failure onset $onset"
        m0o=$dir/m0_onset_$onset
        if ! resumed "$m0o"; then
          rm -rf "$m0o" "$m0o.json" "${m0o}_mono.json"
          $REDS calibrate --model "$dir/m0" --data "$dir/train" --out "$m0o" --failure_onset "$onset" \
            >>"$LOG" 2>&1
          finish "$m0o"
        fi
        evaluate "$task" "$r" "M0 (onset $onset)" "$m0o" "$dir/eval" m0_onset_$onset
        if [ "$LOOP" -gt 0 ]; then
          relabel_into "M0 (onset $onset)" "$m0o" "$dir/rollouts" "$dir/train" \
            "$dir/train_m1_onset_$onset" "$dir/relabel_m0_onset_$onset.json" "$dir/m1_onset_$onset"
          # shellcheck disable=SC2086
          train_and_evaluate "$task" "$r" "M1 (onset $onset)" "$dir/train_m1_onset_$onset" \
            "$dir/m1_onset_$onset" "$dir/eval" --init_model "$m0o" --failure_onset "$onset" $M1_FLAGS
        fi
      done
    fi
    if [ "$VARIANTS" = 1 ]; then
      stage "$task r$r: visual variants"
      gen_set "$dir/train_var" "$task" "expert $(role_seed "$r" train_expert) $N_EXPERT --variants all" \
        "suboptimal $(role_seed "$r" train_subopt) $N_SUBOPT --variants all"
      gen_set "$dir/eval_var" "$task" "expert $e_seed $N_EVAL --variants all" \
        "suboptimal $s_seed $N_EVAL --variants all"
      # The plain model on varied pixels, and a model trained with variants.
      evaluate "$task" "$r" "M0 on variants" "$dir/m0" "$dir/eval_var" m0_var
      # Does its confidence notice? Expert frames of the plain episodes
      # against every frame of the varied ones.
      ood_record "$task" "$r" "visual variants" "$dir/m0" "$dir/eval" "$dir/eval_var"
      train_and_evaluate "$task" "$r" "trained with variants, on variants" "$dir/train_var" "$dir/mvar" "$dir/eval_var"
    fi
  done
done

# One model for several tasks: the training folders of the single-task M0s,
# trained on together (`reds train --data A,B,...`), each task's evaluation.
# train_on_tasks R DIR TASK...: trains DIR/m on the tasks' training episodes
# (DIR made anew unless --resume keeps DIR/m); sets SECS.
train_on_tasks() {
  local r=$1 jdir=$2 data="" t; shift 2
  if ! resumed "$jdir/m"; then rm -rf "$jdir"; mkdir -p "$jdir"; fi
  for t in "$@"; do data+="${data:+,}$OUT/$t/r$r/train"; done
  TRAIN_STEPS=$JOINT_STEPS train_once "$data" "$jdir/m"
}
if [ "$JOINT" = 1 ]; then
  for ((r = FIRST_REPLICATE; r < FIRST_REPLICATE + REPLICATES; ++r)); do
    stage "one model for ${#TASK_LIST[@]} tasks r$r ($JOINT_STEPS steps)"
    train_on_tasks "$r" "$OUT/joint/r$r" "${TASK_LIST[@]}"
    for task in "${TASK_LIST[@]}"; do
      evaluate "$task" "$r" "one model, ${#TASK_LIST[@]} tasks" "$OUT/joint/r$r/m" "$OUT/$task/r$r/eval" \
        "joint_$task" "$SECS"
    done
  done
fi
# Unseen tasks by training: a model that never saw the task, scored from its
# instructions alone.
for held in "${HELD_OUT_LIST[@]}"; do
  others=()
  for task in "${TASK_LIST[@]}"; do [ "$task" = "$held" ] || others+=("$task"); done
  for ((r = FIRST_REPLICATE; r < FIRST_REPLICATE + REPLICATES; ++r)); do
    stage "unseen $held r$r: trained on ${others[*]} ($JOINT_STEPS steps)"
    train_on_tasks "$r" "$OUT/without_$held/r$r" "${others[@]}"
    evaluate "$held" "$r" "unseen: trained without $held" "$OUT/without_$held/r$r/m" \
      "$OUT/$held/r$r/eval" "unseen_$held" "$SECS"
    # Does its confidence notice the task it never saw? Expert frames of one
    # of its training tasks against every frame of the held-out task.
    ood_record "${others[0]}" "$r" "unseen $held (model trained without it)" "$OUT/without_$held/r$r/m" \
      "$OUT/${others[0]}/r$r/eval" "$OUT/$held/r$r/eval"
  done
done

# Unseen tasks: each task's M0 on the next task's evaluation episodes (scored
# from their instructions), against its own task's expert frames.
if [ "${#TASK_LIST[@]}" -gt 1 ] && [ "$SKIP_M0" = 0 ]; then
  for ((i = 0; i < ${#TASK_LIST[@]}; ++i)); do
    task=${TASK_LIST[$i]}; other=${TASK_LIST[$(( (i + 1) % ${#TASK_LIST[@]} ))]}
    for ((r = FIRST_REPLICATE; r < FIRST_REPLICATE + REPLICATES; ++r)); do
      ood_record "$task" "$r" "unseen task $other" "$OUT/$task/r$r/m0" "$OUT/$task/r$r/eval" \
        "$OUT/$other/r$r/eval"
    done
  done
fi

fi  # TABLES_ONLY

# Tables: mean (and spread over replicates when there are several).
fmt='def f: if . == null then "-" else (. * 1000 | round / 1000 | tostring) end;
     def p: if . == null then "-" else ((. * 1000 | round) / 10 | tostring) + "%" end;
     def agg(f): [.[] | f] | if length == 0 or any(. == null) then null else add / length end;
     def spread(f): [.[] | f] | if length < 2 or any(. == null) then "" else
       " ±" + (((max - min) / 2) * 1000 | round / 1000 | tostring) end;'
{
  if [ -n "$TABLES_HEADER" ]; then
  cat "$TABLES_HEADER"
  elif [ "$TABLES_ONLY" = 1 ]; then
  # The rows come from earlier runs: this call's flags say nothing of them.
  echo "# Experiment tables"
  echo
  echo "Made by \`scripts/experiment.sh --tables_only --out $OUT\` from $ROWS, the rows of earlier"
  echo "runs (each run's command is in its flags file); training seconds per row below."
  else
  echo "# Experiment ($SPLIT seeds)"
  echo
  echo "Command: \`scripts/experiment.sh$( [ "$SUITE" = mujoco ] || echo " --suite $SUITE") --tasks $TASKS --replicates $REPLICATES$( [ "$FIRST_REPLICATE" != 0 ] && echo " --first_replicate $FIRST_REPLICATE") --split $SPLIT --expert $N_EXPERT --suboptimal $N_SUBOPT --eval $N_EVAL --steps $STEPS --cameras $CAMERAS${TRAIN_FLAGS:+ --train_flags \"$TRAIN_FLAGS\"}${M1_FLAGS:+ --m1_flags \"$M1_FLAGS\"}$( [ "$LOOP" -gt 0 ] && echo " --loop $LOOP --relabel_keep $RELABEL_KEEP$( [ "$ROUNDS" -gt 1 ] && echo " --rounds $ROUNDS")")${ONSETS:+ --onsets $ONSETS}$( [ "$VARIANTS" = 1 ] && echo " --variants")${METHODS:+ --methods $METHODS}$( [ "$SKIP_M0" = 1 ] && echo " --skip_m0")$( [ "$JOINT" = 1 ] && echo " --joint")${HELD_OUT:+ --held_out $HELD_OUT}$( { [ "$JOINT" = 1 ] || [ -n "$HELD_OUT" ]; } && echo " --joint_steps $JOINT_STEPS")\`"
  echo "($(( $(date +%s) - START )) s on $(nproc) cores, $(date -u +%Y-%m-%d))"
  fi
  echo
  echo "## Reward and subtasks (mean over replicates, ± half the range)"
  echo
  echo "| task | model | expert EPIC labels | expert EPIC dense | expert precision | monotonic expert precision | subopt. EPIC labels | subopt. EPIC dense | subopt. EPIC failure -1 | subopt. precision | subopt. later subtask | train s |"
  echo "|---|---|---|---|---|---|---|---|---|---|---|---|"
  jq -rs "$fmt"'group_by([.task, .variant]) | .[] |
    "| \(.[0].task) | \(.[0].variant) | \(agg(.argmax.expert.epic_labels) | f)\(spread(.argmax.expert.epic_labels))" +
    " | \(agg(.argmax.expert.epic_dense) | f) | \(agg(.argmax.expert.precision) | p) | \(agg(.monotonic.expert.precision) | p)" +
    " | \(agg(.argmax["non-expert"].epic_labels) | f)\(spread(.argmax["non-expert"].epic_labels)) | \(agg(.argmax["non-expert"].epic_dense) | f)" +
    " | \(agg(.argmax["non-expert"].epic_failure) | f) | \(agg(.argmax["non-expert"].precision) | p)" +
    " | \(agg(.argmax["non-expert"].later_share) | p) | \(agg(.seconds) | round) |"' "$ROWS"
  # Each model against the M0 trained on the same data and seeds (same task and
  # replicate): the paired difference is what says whether REDS is below a
  # baseline, since the draw of data moves every model of a replicate together.
  paired='[.[] | select(.argmax["non-expert"].epic_labels != null)] as $rows
    | ([$rows[] | select(.variant == "M0")
        | {key: "\(.task)/\(.replicate)", value: .argmax["non-expert"].epic_labels}] | from_entries) as $m0
    | [$rows[] | select(.variant != "M0") | $m0["\(.task)/\(.replicate)"] as $b | select($b != null)
        | {task, variant, d: (.argmax["non-expert"].epic_labels - $b)}]'
  # The interval is Student's t over the pairs (two-sided 95 %; 1.96 past 30
  # degrees of freedom); an interval that excludes 0 says the difference is
  # more than the replicate-to-replicate spread of the pairs.
  tci='def tci: if length < 2 then "-" else
         (add / length) as $m | ([.[] | (. - $m) * (. - $m)] | add / (length - 1) | sqrt) as $sd
         | ([12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
             2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
             2.052, 2.048, 2.045, 2.042][length - 2] // 1.96) as $t
         | ($t * $sd / (length | sqrt)) as $h | "\($m - $h | f) to \($m + $h | f)" end;'
  paired_rows=$(jq -rs "$fmt$tci$paired"' as $p
    | ($p | group_by([.task, .variant]))
      + ($p | group_by(.variant) | map(select((map(.task) | unique | length) > 1) | map(.task = "every task")))
    | .[] |
    "| \(.[0].task) | \(.[0].variant) | \(length) | \(agg(.d) | f) | \([.[].d] | min | f) / \([.[].d] | max | f)" +
    " | \([.[] | select(.d > 0)] | length) of \(length) | \([.[].d] | tci) |"' "$ROWS")
  if [ -n "$paired_rows" ]; then
    echo
    echo "## Against M0, paired by replicate (suboptimal EPIC labels, the model's minus M0's on the same data and seeds: above 0, M0 is lower)"
    echo
    echo "| task | model | pairs (task, replicate) | mean difference | lowest / highest | M0 lower in | 95 % interval of the mean |"
    echo "|---|---|---|---|---|---|---|"
    echo "$paired_rows"
  fi
  echo
  echo "## Failure detection on the evaluation episodes (all splits; per frame P / R / F1, per episode F1)"
  echo
  echo "| task | model | calibrated cursor P | R | F1 | episode F1 | paper rule P | R | F1 | episode F1 |"
  echo "|---|---|---|---|---|---|---|---|---|---|"
  jq -rs "$fmt"'group_by([.task, .variant]) | .[] |
    "| \(.[0].task) | \(.[0].variant) | \(agg(.argmax.all.cursor_detection.frame_precision) | p) | \(agg(.argmax.all.cursor_detection.frame_recall) | p)" +
    " | \(agg(.argmax.all.cursor_detection.frame_f1) | f) | \(agg(.argmax.all.cursor_detection.episode_f1) | f)" +
    " | \(agg(.argmax.all.paper_detection.frame_precision) | p) | \(agg(.argmax.all.paper_detection.frame_recall) | p)" +
    " | \(agg(.argmax.all.paper_detection.frame_f1) | f) | \(agg(.argmax.all.paper_detection.episode_f1) | f) |"' "$ROWS"
  echo
  echo "## Confidence (StepScore::confidence): mean on expert frames and on failure-phase frames, ROC-AUC of expert frames against failure frames"
  echo
  echo "| task | model | expert confidence | failure-frame confidence | ROC-AUC |"
  echo "|---|---|---|---|---|"
  jq -rs "$fmt"'group_by([.task, .variant]) | .[] |
    "| \(.[0].task) | \(.[0].variant) | \(agg(.argmax.expert.mean_confidence) | f)" +
    " | \(agg(.argmax["non-expert"].failure_confidence) | f) | \(agg(.argmax["non-expert"].confidence_auc) | f)\(spread(.argmax["non-expert"].confidence_auc)) |"' "$ROWS"
  if [ -s "$OUT/confidence.jsonl" ]; then
    echo
    echo "Confidence on the expert evaluation frames of a task the model was trained on (M0: its own"
    echo "task; a model trained without a held-out task: the task named, one of its training tasks)"
    echo "against every frame of other data:"
    echo
    echo "| task | against | expert confidence | their confidence | ROC-AUC |"
    echo "|---|---|---|---|---|"
    jq -rs "$fmt"'group_by([.task, .against]) | .[] |
      "| \(.[0].task) | \(.[0].against) | \(agg(.ood.in_mean) | f) | \(agg(.ood.out_mean) | f)" +
      " | \(agg(.ood.auc) | f)\(spread(.ood.auc)) |"' "$OUT/confidence.jsonl"
  fi
  if [ -s "$OUT/relabel.jsonl" ]; then
    echo
    echo "## Relabelling the loop's unlabelled rollouts with M0 (against the suite's true labels)"
    echo
    echo "| task | relabelled by | rollouts | cursor precision (subtask) | failure P | R | F1 | episode F1 |"
    echo "|---|---|---|---|---|---|---|---|"
    jq -rs "$fmt"'group_by([.task, (.relabeller // "M0")]) | .[] |
      "| \(.[0].task) | \(.[0].relabeller // "M0") | \(agg(.relabel["non-expert"].episodes)) | \(agg(.relabel["non-expert"].precision) | p)" +
      " | \(agg(.relabel["non-expert"].cursor_detection.frame_precision) | p) | \(agg(.relabel["non-expert"].cursor_detection.frame_recall) | p)" +
      " | \(agg(.relabel["non-expert"].cursor_detection.frame_f1) | f) | \(agg(.relabel["non-expert"].cursor_detection.episode_f1) | f) |"' "$OUT/relabel.jsonl"
  fi
  echo
  echo "Plots: $(cd "$OUT" && ls ./*.png 2>/dev/null | tr '\n' ' ')"
} > "$OUT/results.md"
cat "$OUT/results.md"
