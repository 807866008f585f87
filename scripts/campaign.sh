#!/usr/bin/env bash
# The measurement campaign of docs/RESULTS.md, cut into units of one training
# each (plus its data and evaluation), so that it can be spread over sessions
# and machines: a unit is done when its rows are in docs/results/ (committed
# with the repository), so a fresh clone on a new machine goes on with the
# units still missing. Every unit is one scripts/experiment.sh call (its
# --skip_m0 form for a baseline, the joint or a held-out model); splitting
# changes no number, since each training is a process of its own with its own
# seed and data.
#
#   scripts/campaign.sh --list                          # every unit, done or not
#   scripts/campaign.sh --lanes 2 --deadline 16:40      # run missing units, two side by side
#   scripts/campaign.sh --tables                        # the merged tables (results.md)
#
# Flags:
#   --lanes N        units run side by side, one training thread each [2]
#                    (1.26x the trainings per hour of one at two threads,
#                    docs/BENCHMARKS.md "Two trainings side by side")
#   --deadline HH:MM a lane starts no unit whose estimated time would end after
#                    the next HH:MM (tomorrow's when today's has passed), or
#                    with +MINUTES after that many minutes from now; it takes a
#                    shorter one or stops [none]. The
#                    estimate is per method, with its data and evaluation, one
#                    thread beside another unit (the slowest measured, rounded up):
#                    regression, discriminator, ranking 14 min; no_progressive,
#                    no_transformer 17; REDS (M0) 22; video_only 27; 75 for a
#                    three-training unit of the nine tasks
#   --only REGEX     only the units whose name matches [all]
#   --out DIR        the experiment calls' folders, DIR/<unit>, and the data sets
#                    they share, DIR/data (scripts/experiment.sh --data_cache) [campaign-out];
#                    runs side by side on one DIR (e.g. a second with --only for a
#                    short unit) never take the same unit (DIR/claims)
#   --list           print the units and which are done, then stop
#   --tables         write docs/results/comparison/results.md,
#                    docs/results/nine/results.md and
#                    docs/results/metaworld/results.md from the rows there, then stop
# Environment: BUILD_DIR [build]; UNIT_MINUTES, minutes per 1500-step training
# for every unit instead of the per-method estimates [unset]; CAMPAIGN_RESULTS, where the
# rows go [docs/results]; CAMPAIGN_FLAGS, extra scripts/experiment.sh flags of
# every unit (the test: --reduced).
# Needs the build (scripts/build.sh); each finished unit's rows are copied to
# its file under docs/results/ (commit them), its log is in DIR/<unit>/log.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
# The whole script is one block, read before it runs: editing this file (or
# scripts/experiment.sh, of which each run uses a copy) while a campaign runs
# changes nothing in it.
{
LANES=2
DEADLINE=""
ONLY=""
OUT=campaign-out
MODE=run
while [ $# -gt 0 ]; do
  case "$1" in
    --lanes) LANES=$2; shift 2 ;;
    --deadline) DEADLINE=$2; shift 2 ;;
    --only) ONLY=$2; shift 2 ;;
    --out) OUT=$2; shift 2 ;;
    --list) MODE=list; shift ;;
    --tables) MODE=tables; shift ;;
    -h|--help) sed -n '2,/^[^#]/{/^#/p}' "$0"; exit 0 ;;
    *) echo "campaign: unknown flag $1" >&2; exit 2 ;;
  esac
done
[[ "$LANES" =~ ^[1-9]$ ]] || { echo "campaign: --lanes must be 1-9" >&2; exit 2; }
RESULTS=${CAMPAIGN_RESULTS:-docs/results}
COMPARISON_TASKS=(push peg_insert drawer_open door_open)
METHODS=(regression no_progressive no_transformer video_only discriminator ranking)
NINE=drawer_open,drawer_close,door_open,door_close,window_open,window_close,button_press,push,peg_insert
# Minutes a unit of one 1500-step training takes beside another, with its data
# and evaluation (campaign logs of 2026-12-20/21: regression 9-10, discriminator
# 7-9, ranking 11-12, no_progressive and no_transformer 13-14, M0 16-19,
# video_only 23), rounded up so that a lane rarely runs past the deadline.
declare -A METHOD_MINUTES=([regression]=14 [discriminator]=14 [ranking]=14
  [no_progressive]=17 [no_transformer]=17 [video_only]=27 [m0]=22)
# Every unit: NAME, its rows file, its cost in 1500-step trainings, its
# estimated minutes, its flags.
NAMES=(); FILES=(); COSTS=(); MINUTES=(); FLAGS=()
unit() {  # unit NAME FILE COST MINUTES FLAG...
  NAMES+=("$1"); FILES+=("$2"); COSTS+=("$3")
  if [ -n "${UNIT_MINUTES:-}" ]; then MINUTES+=($(($3 * UNIT_MINUTES))); else MINUTES+=("$4"); fi
  FLAGS+=("$(printf '%q ' "${@:5}")")
}
COMMON=(--split test --steps 1500 --train_flags "--threads 1")
# One model for the nine tasks and the two unseen tasks (replicate 0;
# --joint_steps chosen on validation seeds, docs/RESULTS.md). The single-task
# M0s of the four comparison tasks are the comparison's replicate-0 rows
# (same seeds and flags).
unit nine_joint "$RESULTS/nine/joint.jsonl" 3 75 --tasks "$NINE" "${COMMON[@]}" --skip_m0 --joint --joint_steps 4500
for held in door_close window_close; do
  unit "nine_without_$held" "$RESULTS/nine/without_$held.jsonl" 3 75 --tasks "$NINE" "${COMMON[@]}" \
    --skip_m0 --held_out "$held" --joint_steps 4500
done
for task in drawer_close door_close window_open window_close button_press; do
  unit "nine_${task}_m0" "$RESULTS/nine/${task}_m0.jsonl" 1 "${METHOD_MINUTES[m0]}" --tasks "$task" "${COMMON[@]}"
done
# The baseline comparison, replicates 1 and 2 (replicate 0 ran as one call a
# task: docs/results/comparison/<task>_r0.jsonl).
for r in 1 2; do
  for task in "${COMPARISON_TASKS[@]}"; do
    unit "${task}_r${r}_m0" "$RESULTS/comparison/${task}_r${r}_m0.jsonl" 1 "${METHOD_MINUTES[m0]}" \
      --tasks "$task" --first_replicate "$r" "${COMMON[@]}"
    for method in "${METHODS[@]}"; do
      unit "${task}_r${r}_$method" "$RESULTS/comparison/${task}_r${r}_$method.jsonl" 1 "${METHOD_MINUTES[$method]}" \
        --tasks "$task" --first_replicate "$r" "${COMMON[@]}" --skip_m0 --methods "$method"
    done
  done
done
# The paper's benchmark (docs/METAWORLD.md, "The paper's tables"): Meta-World
# tasks, three replicates, the corner camera; per task and replicate REDS with
# labelled failures (ours), REDS under the paper's protocol (M0 on the experts
# alone, then one relabel round on unlabelled rollouts: M1), and the ORIL- and
# Rank2Reward-style baselines on ours' data. Minutes: a unit's share of the
# Meta-World data (66 episodes of 250 steps per task and replicate, about 20 s
# each on one core, made by the first unit that needs them and cached) and
# its trainings beside another unit.
MW_TASKS=(push door-open peg-insert-side sweep-into)
MW_SETUP=(--suite metaworld --split test --steps 1500)
MW_COMMON=("${MW_SETUP[@]}" --train_flags "--threads 1")
MW_ANCHORS=("${MW_SETUP[@]}" --train_flags "--threads 1 --anchor_sampling subtask")
for r in 0 1 2; do
  for task in "${MW_TASKS[@]}"; do
    unit "mw_${task}_r${r}_m0" "$RESULTS/metaworld/${task}_r${r}_m0.jsonl" 1 40 \
      --tasks "$task" --first_replicate "$r" "${MW_COMMON[@]}"
    unit "mw_${task}_r${r}_paper" "$RESULTS/metaworld/${task}_r${r}_paper.jsonl" 2 45 \
      --tasks "$task" --first_replicate "$r" "${MW_COMMON[@]}" --suboptimal 0 --loop 10 \
      --row_prefix "paper's protocol: "
    for method in discriminator rank2reward; do
      unit "mw_${task}_r${r}_$method" "$RESULTS/metaworld/${task}_r${r}_$method.jsonl" 1 30 \
        --tasks "$task" --first_replicate "$r" "${MW_COMMON[@]}" --skip_m0 --methods "$method"
    done
    # The two REDS rows again with anchor windows drawn by subtask (chosen on
    # validation seeds: docs/METAWORLD.md, "Anchor windows by subtask").
    unit "mw_${task}_r${r}_m0a" "$RESULTS/metaworld/${task}_r${r}_m0a.jsonl" 1 40 \
      --tasks "$task" --first_replicate "$r" "${MW_ANCHORS[@]}" --row_prefix "anchors by subtask: "
    unit "mw_${task}_r${r}_papera" "$RESULTS/metaworld/${task}_r${r}_papera.jsonl" 2 45 \
      --tasks "$task" --first_replicate "$r" "${MW_ANCHORS[@]}" --suboptimal 0 --loop 10 \
      --row_prefix "paper's protocol, anchors by subtask: "
  done
done
# The paper's unseen-task experiment on Meta-World (replicate 0): one model on
# Door Open, Drawer Open and Drawer Close, scored on Door Close and on Window
# Close from their instructions alone (one call per unseen task, each the
# same three-task training), beside single-task models trained on each.
MW_SEEN=door-open,drawer-open,drawer-close
for unseen in door-close window-close; do
  unit "mw_unseen_${unseen}_r0" "$RESULTS/metaworld/unseen_${unseen}_r0.jsonl" 3 120 \
    --tasks "$MW_SEEN,$unseen" "${MW_COMMON[@]}" --skip_m0 --held_out "$unseen" --joint_steps 4500
  unit "mw_${unseen}_r0_m0" "$RESULTS/metaworld/${unseen}_r0_m0.jsonl" 1 40 \
    --tasks "$unseen" "${MW_COMMON[@]}"
done
# The same pair with anchor windows drawn by subtask: Door Close's single-task
# model collapses onto its last subtask with anchors by frame, so the unseen
# task is also compared with a reference that does not (docs/METAWORLD.md).
unit "mw_unseen_door-close_r0a" "$RESULTS/metaworld/unseen_door-close_r0a.jsonl" 3 120 \
  --tasks "$MW_SEEN,door-close" "${MW_ANCHORS[@]}" --skip_m0 --held_out door-close --joint_steps 4500 \
  --row_prefix "anchors by subtask: "
unit "mw_door-close_r0_m0a" "$RESULTS/metaworld/door-close_r0_m0a.jsonl" 1 40 \
  --tasks door-close "${MW_ANCHORS[@]}" --row_prefix "anchors by subtask: "

if [ "$MODE" = tables ]; then
  for set in comparison nine metaworld; do
    compgen -G "$RESULTS/$set/*.jsonl" > /dev/null || continue
    tmp=$(mktemp -d)
    cat "$RESULTS/$set"/*.jsonl > "$tmp/rows.jsonl"
    # The nine-task table compares with the single-task models of every task,
    # the comparison tasks' among them.
    if [ "$set" = nine ]; then
      for task in "${COMPARISON_TASKS[@]}"; do
        [ -f "$RESULTS/comparison/${task}_r0.jsonl" ] || continue
        jq -c 'select(.variant == "M0" and .replicate == 0)' "$RESULTS/comparison/${task}_r0.jsonl" >> "$tmp/rows.jsonl"
      done
      cat "$RESULTS/nine"/*.confidence 2>/dev/null > "$tmp/confidence.jsonl" || true
    fi
    cat "$RESULTS/$set"/*.relabel 2>/dev/null > "$tmp/relabel.jsonl" || true
    # Say where the rows came from (not the temporary folder they were merged in).
    { echo "# Campaign tables: $set"; echo
      echo "Made by \`scripts/campaign.sh --tables\` from the rows in $RESULTS/$set/ (one file a unit of"
      echo "scripts/campaign.sh, whose flags are there$(
        [ "$set" = nine ] && echo "; and the single-task M0 rows of replicate 0 in $RESULTS/comparison/")$(
        [ "$set" = comparison ] && echo "; replicate 0: one file a task, a whole call each")); training"
      echo "seconds per row below."; } > "$tmp/header.md"
    bash scripts/experiment.sh --tables_only --tables_header "$tmp/header.md" --out "$tmp" > /dev/null
    if [ "$set" = metaworld ]; then
      # The paper's EPIC tables beside ours (docs/METAWORLD.md): REDS
      # (0.491 ...), ORIL and Rank2Reward against Meta-World's dense reward
      # on its agent's rollouts, and REDS against the segmentations.
      PAPER='{"door-open":[0.491,0.707,0.565,0.487],"push":[0.538,0.707,0.684,0.513],
              "peg-insert-side":[0.467,0.699,0.581,0.438],"sweep-into":[0.467,0.700,0.641,0.429]}'
      { echo
        echo "## Beside the paper: EPIC on held-out rollouts (ours: mean over the replicates done; the paper's from its tables)"
        echo
        echo "Not like for like: the paper's rollouts come from the agent it trained, ours from perturbed scripted policies (docs/METAWORLD.md)."
        echo
        echo "| task | replicates | REDS (labelled failures) | REDS, the paper's protocol (M1) | REDS, anchors by subtask (labelled failures) | REDS, anchors by subtask, the paper's protocol (M1) | ORIL-style | Rank2Reward-style | paper: REDS | paper: ORIL | paper: Rank2Reward | REDS against the segmentations | paper: REDS against the segmentations |"
        echo "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
        jq -rs --argjson paper "$PAPER" '
          . as $rows | ["door-open", "push", "peg-insert-side", "sweep-into"][] as $t |
          def mean(v; k): [$rows[] | select(.task == $t and .variant == v) | .argmax["non-expert"][k]]
            | if length == 0 then "-" else (add / length * 1000 | round / 1000 | tostring) end;
          def count(v): [$rows[] | select(.task == $t and .variant == v)] | length;
          $paper[$t] as $p |
          "| \($t) | \(count("M0")) | \(mean("M0"; "epic_dense")) | \(mean("paper'"'"'s protocol: M1"; "epic_dense")) | \(mean("anchors by subtask: M0"; "epic_dense")) | \(mean("paper'"'"'s protocol, anchors by subtask: M1"; "epic_dense")) | \(mean("method discriminator"; "epic_dense")) | \(mean("method rank2reward"; "epic_dense")) | \($p[0]) | \($p[1]) | \($p[2]) | \(mean("M0"; "epic_labels")) | \($p[3]) |"
        ' "$tmp/rows.jsonl"; } >> "$tmp/results.md"
    fi
    cp "$tmp/results.md" "$RESULTS/$set/results.md.tmp"
    mv "$RESULTS/$set/results.md.tmp" "$RESULTS/$set/results.md"
    rm -rf "$tmp"
    echo "campaign: wrote $RESULTS/$set/results.md"
  done
  exit 0
fi

done_unit() { [ -s "${FILES[$1]}" ]; }
selected() { [ -z "$ONLY" ] || [[ "${NAMES[$1]}" =~ $ONLY ]]; }
if [ "$MODE" = list ]; then
  left=0 minutes=0
  for i in "${!NAMES[@]}"; do
    selected "$i" || continue
    if done_unit "$i"; then state=done; else
      state=missing; left=$((left + COSTS[i])); minutes=$((minutes + MINUTES[i]))
    fi
    printf '%-32s %-8s %3s min  %s\n' "${NAMES[$i]}" "$state" "${MINUTES[$i]}" "${FILES[$i]}"
  done
  echo "campaign: $left trainings of 1500 steps left (about $((minutes / LANES)) minutes at $LANES lanes)"
  exit 0
fi

BUILD=${BUILD_DIR:-build}
[ -x "$BUILD/model/reds" ] && [ -x "$BUILD/sim/reds-sim" ] || { echo "campaign: build first (scripts/build.sh)" >&2; exit 1; }
end_s=""
if [ -n "$DEADLINE" ]; then
  # HH:MM is the next time the clock reads it (a run started at 23:50 with
  # 02:30 means tomorrow's); +MINUTES counts from now.
  if [[ "$DEADLINE" =~ ^\+([0-9]+)$ ]]; then
    end_s=$(( $(date +%s) + 10#${BASH_REMATCH[1]} * 60 ))
  elif [[ "$DEADLINE" =~ ^[0-9]{1,2}:[0-9]{2}$ ]] && end_s=$(date -d "$DEADLINE" +%s 2>/dev/null); then
    [ "$end_s" -gt "$(date +%s)" ] || end_s=$(( end_s + 86400 ))
  else
    echo "campaign: --deadline takes HH:MM or +MINUTES" >&2; exit 2
  fi
  echo "campaign: deadline $(date -d "@$end_s" '+%F %H:%M')"
fi
mkdir -p "$OUT/claims" "$OUT/snapshot"
# Each run executes its own copy of experiment.sh: a second run started beside
# this one must not rewrite the file this run's units are executing.
SNAP=$(mktemp -d "$(realpath "$OUT")/snapshot/run.XXXXXX")
cp scripts/experiment.sh "$SNAP/experiment.sh"
BUILD=$(realpath "$BUILD")
DATA=$(realpath "$OUT")/data  # the data sets, made once for every unit that needs them
# A claim is a folder holding its run's PID, made whole by one rename. A run
# removes only the claims of runs no longer alive (a unit's folder resumes),
# so two runs side by side never take the same unit; a claim being made
# (.new.*) is left alone until it holds its PID.
for c in "$OUT/claims"/*/ "$OUT/claims"/.new.*/; do
  [ -d "$c" ] || continue
  pid=$(cat "$c/owner" 2>/dev/null || true)
  if [ -z "$pid" ] && [[ "$c" == */.new.* ]]; then continue; fi
  if [ -z "$pid" ] || ! kill -0 "$pid" 2>/dev/null; then rm -rf "$c"; fi
done
claim() {  # claim NAME: succeeds when this run now owns unit NAME
  local tmp
  tmp=$(mktemp -d "$OUT/claims/.new.XXXXXX")
  echo $$ > "$tmp/owner"
  mv -T "$tmp" "$OUT/claims/$1" 2>/dev/null && return 0
  rm -rf "$tmp"; return 1
}
log() { echo "campaign: $(date -u '+%H:%M:%S') $*"; }

lane() {  # lane ID: takes missing units one at a time until none is left
  local id=$1 i minutes t0
  while true; do
    local took=""
    for i in "${!NAMES[@]}"; do
      selected "$i" || continue
      done_unit "$i" && continue
      minutes=${MINUTES[$i]}
      if [ -n "$end_s" ] && [ $(( $(date +%s) + minutes * 60 )) -gt "$end_s" ]; then continue; fi
      claim "${NAMES[$i]}" || continue
      took=$i; break
    done
    [ -n "$took" ] || { log "lane $id: nothing left that fits"; return 0; }
    i=$took
    log "lane $id: ${NAMES[$i]} started (about $minutes min)"
    t0=$(date +%s)
    local dir=$OUT/${NAMES[$i]}
    mkdir -p "$dir"
    # shellcheck disable=SC2086  # FLAGS[i] is printf %q-quoted
    if eval "BUILD_DIR=$(printf '%q' "$BUILD") REDS_SOURCE_DIR=$(printf '%q' "$PWD") bash $(printf '%q' "$SNAP/experiment.sh") ${FLAGS[$i]} \
        ${CAMPAIGN_FLAGS:-} --out $(printf '%q' "$(realpath "$dir")") --data_cache $(printf '%q' "$DATA") --resume" \
        > "$dir.console" 2>&1; then
      mkdir -p "$(dirname "${FILES[$i]}")"
      cp "$dir/rows.jsonl" "${FILES[$i]}.tmp" && mv "${FILES[$i]}.tmp" "${FILES[$i]}"
      if [ -s "$dir/confidence.jsonl" ]; then
        cp "$dir/confidence.jsonl" "${FILES[$i]%.jsonl}.confidence"
      fi
      if [ -s "$dir/relabel.jsonl" ]; then
        cp "$dir/relabel.jsonl" "${FILES[$i]%.jsonl}.relabel"
      fi
      log "lane $id: ${NAMES[$i]} finished in $(( $(date +%s) - t0 )) s -> ${FILES[$i]}"
    else
      log "lane $id: ${NAMES[$i]} FAILED (see $dir.console and $dir/log.txt)"
    fi
  done
}
for ((l = 1; l <= LANES; ++l)); do
  lane "$l" &
  sleep 2
done
wait
rm -rf "$SNAP"
# This run's claims go with it (a unit that failed is taken again next time).
for c in "$OUT/claims"/*/; do
  if [ "$(cat "$c/owner" 2>/dev/null)" = $$ ]; then rm -rf "$c"; fi
done
log "all lanes stopped"
exit 0
}
