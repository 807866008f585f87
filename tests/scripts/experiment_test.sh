#!/usr/bin/env bash
# The experiment runner in its reduced mode (a few episodes, 30 steps, one
# relabel rounds with their own M1 flags, one baseline method, the visual
# variants, one failure onset arm; resumed after it finished and after a
# stop; then one model for two tasks and a held-out task; --skip_m0 and two
# units of scripts/campaign.sh): it must produce every table and the plots,
# and refuse seed ranges that overlap. Usage: experiment_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: experiment_test.sh BUILD_DIR}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }

# Overlapping seed ranges are refused before any data is made.
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --tasks push --expert 20000 --out "$OUT/overlap" >"$OUT/overlap.log" 2>&1; then
  fail "overlapping seed ranges were accepted"
fi
grep -q "overlap" "$OUT/overlap.log" || fail "no overlap message: $(cat "$OUT/overlap.log")"
[ ! -d "$OUT/overlap/push" ] || fail "data was made despite overlapping seeds"
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --tasks push --rounds 2 --out "$OUT/rounds" >"$OUT/rounds.log" 2>&1; then
  fail "--rounds 2 without --loop was accepted"
fi
grep -q "rounds" "$OUT/rounds.log" || fail "no --rounds message: $(cat "$OUT/rounds.log")"
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --tasks push --onsets later --out "$OUT/onset" >"$OUT/onset.log" 2>&1; then
  fail "an unknown --onsets value was accepted"
fi
grep -q "onsets" "$OUT/onset.log" || fail "no --onsets message: $(cat "$OUT/onset.log")"
# --render_detail takes the suite's two details, and only for the suite.
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --tasks push --render_detail coarse --out "$OUT/detail" >"$OUT/detail.log" 2>&1; then
  fail "an unknown --render_detail was accepted"
fi
grep -q -- "--render_detail must be reference or fast" "$OUT/detail.log" || fail "no --render_detail message: $(cat "$OUT/detail.log")"
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --suite metaworld --render_detail fast --out "$OUT/detail" >"$OUT/detail.log" 2>&1; then
  fail "--render_detail fast was accepted with --suite metaworld"
fi
grep -q -- "--render_detail is the project's suite's" "$OUT/detail.log" || fail "no --render_detail / metaworld message: $(cat "$OUT/detail.log")"
[ ! -d "$OUT/detail" ] || fail "a refused --render_detail made its output folder"

RUN_FLAGS=(--reduced --tasks push --loop 2 --relabel_keep all,failures,none --rounds 2 --methods discriminator
           --variants --onsets run_start --m1_flags "--failure_contrastive off" --out "$OUT/run")
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh "${RUN_FLAGS[@]}" >"$OUT/run.log" 2>&1 \
  || { tail -n 40 "$OUT/run.log"; tail -n 40 "$OUT/run/log.txt" 2>/dev/null; fail "the runner failed"; }
results=$OUT/run/results.md
[ -s "$results" ] || fail "no results.md"
grep -q "^| push | M0 | [0-9.]* | [0-9.]* |" "$results" || fail "no M0 row with numbers: $(cat "$results")"
grep -q "^| push | M1 |" "$results" || fail "no M1 (relabel loop) row"
grep -q "^| push | M1 (failures only) |" "$results" || fail "no M1 row for --relabel_keep failures"
grep -q "^| push | M1 (control: no rollouts) |" "$results" || fail "no control row for --relabel_keep none"
# The second round: fresh rollouts relabelled by M1, M2 fine-tuned from M1.
grep -q "^| push | M2 | [0-9.]* |" "$results" || fail "no M2 row for --rounds 2"
grep -q "^| push | M1 | 2 |" "$results" || fail "no relabelling row for M1 (round 2)"
[ "$(find "$OUT/run/push/r0/rollouts2" -name episode.json | wc -l)" = 2 ] \
  || fail "round 2 did not generate its own 2 rollouts"
jq -e '.training.init_model | endswith("/m1")' "$OUT/run/push/r0/m2/manifest.json" >/dev/null \
  || fail "M2 was not fine-tuned from M1"
grep -q "^| push | method discriminator | [0-9.]* |" "$results" || fail "no row for --methods discriminator"
grep -q "Failure detection" "$results" || fail "no failure-detection table"
grep -q "^## Relabelling" "$results" || fail "no relabelling table"
# The onset arm: M0 recalibrated, its relabelling, and the M1 trained on it.
grep -q "^| push | M0 (onset run_start) | [0-9.]* |" "$results" || fail "no M0 row for --onsets run_start"
grep -q "^| push | M1 (onset run_start) | [0-9.]* |" "$results" || fail "no M1 row for --onsets run_start"
grep -q "^| push | M0 (onset run_start) | 2 |" "$results" || fail "no relabelling row for the onset arm"
grep -q "^| push | M0 | 2 |" "$results" || fail "no relabelling row for M0"
jq -e '[.tasks[].failure_onset] == ["run_start"]' "$OUT/run/push/r0/m1_onset_run_start/manifest.json" >/dev/null \
  || fail "the onset arm's M1 was not calibrated with its onset"
# --m1_flags reach every M1 fine-tune (loop and onset arm), not M0.
for m in m1 m1_failures m1_none m1_onset_run_start m2; do
  jq -e '.training.failure_contrastive == "off"' "$OUT/run/push/r0/$m/manifest.json" >/dev/null \
    || fail "$m was not trained with --m1_flags"
done
jq -e '.training.failure_contrastive == "separate"' "$OUT/run/push/r0/m0/manifest.json" >/dev/null \
  || fail "M0 was trained with --m1_flags"
grep -q -- '--m1_flags "--failure_contrastive off"' "$results" || fail "the command line misses --m1_flags"
# The confidence tables: per model, and the M0 against the varied episodes.
confidence=$(sed -n '/^## Confidence/,/^## Relabelling/p' "$results")
echo "$confidence" | grep -q "^| push | M0 | [0-9][0-9.]* | [0-9.-][0-9.]* | [0-9.-][0-9.]* |" \
  || fail "no confidence row for M0: $confidence"
echo "$confidence" | grep -q "^| push | visual variants | [0-9][0-9.]* | [0-9][0-9.]* | [0-9][0-9.]* |" \
  || fail "no confidence row against the visual variants: $confidence"
grep -q "^| push | trained with variants, on variants |" "$results" || fail "no variants row"
for png in push_r0_expert.png push_r0_failed.png push_r0_discriminator_expert.png push_r0_discriminator_failed.png \
           push_r0_methods_expert.png push_r0_methods_failed.png; do
  [ -s "$OUT/run/$png" ] || fail "missing plot $png"
done
# The methods' overlay: one column per model, every step of the episode.
header=$(head -n 1 "$OUT/run/push/r0/methods_expert.csv")
[ "$header" = "step,true_subtask,reds,discriminator" ] || fail "methods CSV header: $header"
[ "$(wc -l < "$OUT/run/push/r0/methods_expert.csv")" -gt 2 ] || fail "methods CSV has no steps"
# --resume after a stop: what finished is kept (no training, the same rows), what
# did not is made again, and other flags are refused. since_resume: the log of
# the last (resumed) call.
since_resume() { tail -n +"$((log_lines + 1))" "$OUT/run/log.txt"; }
cp "$OUT/run/rows.jsonl" "$OUT/rows_before.jsonl"
log_lines=$(wc -l < "$OUT/run/log.txt")
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh "${RUN_FLAGS[@]}" --resume >"$OUT/resume.log" 2>&1 \
  || { since_resume | tail -n 40; fail "the resumed run failed"; }
cmp -s "$OUT/rows_before.jsonl" "$OUT/run/rows.jsonl" || fail "a resumed finished run changed its rows"
kept=$(since_resume | grep -c "kept from before the stop" || true)
[ "$kept" = 8 ] || fail "the resumed run kept $kept of the 8 models"
since_resume | grep -q "training [0-9]* steps on" && fail "the resumed finished run trained"
# A stop during the discriminator's training: its model and marker are missing.
rm -rf "$OUT/run/push/r0/m_discriminator" "$OUT/run/push/r0/m_discriminator.done"
log_lines=$(wc -l < "$OUT/run/log.txt")
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh "${RUN_FLAGS[@]}" --resume >"$OUT/resume2.log" 2>&1 \
  || { since_resume | tail -n 40; fail "the run resumed after a stop failed"; }
[ -f "$OUT/run/push/r0/m_discriminator/manifest.json" ] || fail "the stopped model was not trained again"
kept=$(since_resume | grep -c "kept from before the stop" || true)
[ "$kept" = 7 ] || fail "after a stop the resumed run kept $kept of the 7 finished models"
[ "$(since_resume | grep -c "training [0-9]* steps on")" = 1 ] || fail "the resumed run trained more than the stopped model"
jq -c 'select(.variant != "method discriminator")' "$OUT/rows_before.jsonl" > "$OUT/a.jsonl"
jq -c 'select(.variant != "method discriminator")' "$OUT/run/rows.jsonl" > "$OUT/b.jsonl"
cmp -s "$OUT/a.jsonl" "$OUT/b.jsonl" || fail "resuming changed the rows of the kept models"
[ "$(jq -c 'select(.variant == "method discriminator")' "$OUT/run/rows.jsonl" | wc -l)" = 1 ] \
  || fail "no single row for the model trained again"
# A stop during a training after its first checkpoint (experiment.sh
# checkpoints every 10 steps in reduced mode): the resumed run continues that
# training from it, and no checkpoint is left once the models are written.
rm -rf "$OUT/run/push/r0/m_discriminator" "$OUT/run/push/r0/m_discriminator.done"
checkpoint="$OUT/run/push/r0/m_discriminator.checkpoint/checkpoint.json"
BUILD_DIR=$BUILD_DIR setsid bash scripts/experiment.sh "${RUN_FLAGS[@]}" --resume >"$OUT/resume_kill.log" 2>&1 &
run_pid=$!
for _ in $(seq 2400); do [ -f "$checkpoint" ] && break; sleep 0.05; done
kill -KILL -- -"$run_pid" 2>/dev/null || true
wait "$run_pid" 2>/dev/null || true
# A killed process still finishes the system call it was in (the trainer may
# be moving its last checkpoint aside to replace it): wait until no live
# process of the group is left before looking.
group_alive() {  # group_alive PGID: a process of group PGID that is not a zombie
  local f line state pgrp
  for f in /proc/[0-9]*/stat; do
    line=$(cat "$f" 2>/dev/null) || continue
    read -r state _ pgrp _ <<<"${line##*) }"
    [ "$pgrp" = "$1" ] && [ "$state" != Z ] && return 0
  done
  return 1
}
for _ in $(seq 200); do group_alive "$run_pid" || break; sleep 0.05; done
group_alive "$run_pid" && fail "the stopped run's processes outlived SIGKILL"
# The checkpoint to continue from is in place, or, when the stop came while it
# was being replaced, moved aside (the resumed run puts it back).
[ -f "$checkpoint" ] || checkpoint=$(ls -dt "$(dirname "$checkpoint")".old-*/checkpoint.json 2>/dev/null | head -n 1 || true)
[ -n "$checkpoint" ] && [ -f "$checkpoint" ] || fail "no checkpoint of the stopped training"
[ ! -f "$OUT/run/push/r0/m_discriminator.done" ] || fail "the training finished before the stop"
step=$(jq .step "$checkpoint")
log_lines=$(wc -l < "$OUT/run/log.txt")
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh "${RUN_FLAGS[@]}" --resume >"$OUT/resume4.log" 2>&1 \
  || { since_resume | tail -n 40; fail "the run resumed after a stop mid-training failed"; }
since_resume | grep -q "continuing .*m_discriminator from its checkpoint at step $step" \
  || { since_resume | tail -n 40; fail "the stopped training did not continue from its checkpoint (step $step)"; }
jq -e ".training.resumed_at == [$step]" "$OUT/run/push/r0/m_discriminator/manifest.json" >/dev/null \
  || fail "the resumed model's manifest does not say where it resumed"
leftover=$(find "$OUT/run" -name '*.checkpoint*')
[ -z "$leftover" ] || fail "checkpoints left behind: $leftover"
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --reduced --tasks push --out "$OUT/run" --resume \
  >"$OUT/resume3.log" 2>&1; then
  fail "--resume with other flags was accepted"
fi
grep -q "needs the flags" "$OUT/resume3.log" || fail "no message for --resume with other flags"
# One model for two tasks, and a task scored by a model that never saw it; run
# as replicate 1 (its own seed block) to check that a campaign can split
# replicates over calls and merge their rows.
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --reduced --tasks push --joint --out "$OUT/one" >"$OUT/one.log" 2>&1; then
  fail "--joint with one task was accepted"
fi
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --reduced --tasks push,drawer_open --joint --held_out drawer_open \
  --first_replicate 1 --out "$OUT/joint" >"$OUT/joint.log" 2>&1 \
  || { tail -n 40 "$OUT/joint.log"; tail -n 40 "$OUT/joint/log.txt" 2>/dev/null; fail "the joint run failed"; }
joint=$OUT/joint/results.md
for task in push drawer_open; do
  grep -q "^| $task | one model, 2 tasks | [0-9.]* |" "$joint" || fail "no joint row for $task: $(cat "$joint")"
done
grep -q "^| drawer_open | unseen: trained without drawer_open | [0-9.]* |" "$joint" || fail "no unseen-task row"
# The held-out model was trained on push alone.
jq -e -s 'map(select(.task == "push" and .against == "unseen drawer_open (model trained without it)"
  and .ood.auc != null)) | length == 1' "$OUT/joint/confidence.jsonl" >/dev/null \
  || fail "no confidence row for the held-out task: $(cat "$OUT/joint/confidence.jsonl")"
jq -e '[.tasks[].name] == ["push"]' "$OUT/joint/without_drawer_open/r1/m/manifest.json" >/dev/null \
  || fail "the held-out model knows other tasks than push"
jq -e '[.tasks[].name] | sort == ["drawer_open", "push"]' "$OUT/joint/joint/r1/m/manifest.json" >/dev/null \
  || fail "the joint model does not know both tasks"
[ ! -d "$OUT/joint/push/r0" ] || fail "--first_replicate 1 also ran replicate 0"
cmp -s "$OUT/run/push/r0/train/ep_000000/episode.json" "$OUT/joint/push/r1/train/ep_000000/episode.json" \
  && fail "replicate 1 trained on replicate 0's episodes"
jq -e -s 'map(.replicate) | unique == [1]' "$OUT/joint/rows.jsonl" >/dev/null \
  || fail "the rows of --first_replicate 1 are not replicate 1"
# Merged rows of the two calls: push's M0 has two replicates, so a spread.
mkdir -p "$OUT/merged"
cat "$OUT/run/rows.jsonl" "$OUT/joint/rows.jsonl" > "$OUT/merged/rows.jsonl"
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --tables_only --out "$OUT/merged" >"$OUT/merged.log" 2>&1 \
  || fail "--tables_only on merged rows failed: $(cat "$OUT/merged.log")"
grep -q "^| push | M0 | [0-9.]* ±[0-9.]* |" "$OUT/merged/results.md" \
  || fail "no spread over the merged replicates: $(cat "$OUT/merged/results.md")"
# Its flags are not the rows' (defaults such as --steps 3000): no command line.
grep -q "^Command:" "$OUT/merged/results.md" && fail "--tables_only printed its own flags as the rows' command"
grep -q "^Made by \`scripts/experiment.sh --tables_only" "$OUT/merged/results.md" \
  || fail "--tables_only does not say where its rows came from"
# --skip_m0 (a campaign's unit of one training): no M0, the method's row, the
# same training data as the full call; refused beside what starts from M0.
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --reduced --tasks push --skip_m0 --loop 2 --out "$OUT/skip_loop" \
  >"$OUT/skip_loop.log" 2>&1; then
  fail "--skip_m0 with --loop was accepted"
fi
grep -q "skip_m0" "$OUT/skip_loop.log" || fail "no --skip_m0 message: $(cat "$OUT/skip_loop.log")"
# The campaign (scripts/campaign.sh) runs such units, here reduced, and keeps
# each one's rows in its results folder: two units of replicate 1 of push, one
# after the other, so that the second takes its data sets from the first's.
results_dir=$OUT/campaign_results
CAMPAIGN_RESULTS=$results_dir CAMPAIGN_FLAGS=--reduced BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 \
  --only '^push_r1_(m0|ranking)$' --out "$OUT/campaign" >"$OUT/campaign.log" 2>&1 \
  || { cat "$OUT/campaign.log"; fail "the campaign failed"; }
grep -q "FAILED" "$OUT/campaign.log" && { cat "$OUT/campaign.log"; fail "a campaign unit failed"; }
jq -e -s 'map(.variant) == ["M0"]' "$results_dir/comparison/push_r1_m0.jsonl" >/dev/null \
  || fail "the M0 unit's rows: $(cat "$results_dir/comparison/push_r1_m0.jsonl")"
jq -e -s 'map(.variant) == ["method ranking"] and map(.replicate) == [1]' "$results_dir/comparison/push_r1_ranking.jsonl" \
  >/dev/null || fail "the ranking unit's rows: $(cat "$results_dir/comparison/push_r1_ranking.jsonl")"
[ ! -d "$OUT/campaign/push_r1_ranking/push/r1/m0" ] || fail "--skip_m0 trained M0"
cmp -s "$OUT/campaign/push_r1_m0/push/r1/train/ep_000000/episode.json" \
  "$OUT/campaign/push_r1_ranking/push/r1/train/ep_000000/episode.json" || fail "the units trained on other data"
[ "$(grep -c "copied from the cache" "$OUT/campaign/push_r1_ranking/log.txt")" = 2 ] \
  || fail "the second unit did not take its two data sets from the cache"
list=$(CAMPAIGN_RESULTS=$results_dir bash scripts/campaign.sh --list --only '^push_r1_')
echo "$list" | grep -q "^push_r1_ranking  *done" || fail "--list does not show the finished unit: $list"
echo "$list" | grep -q "^push_r1_regression  *missing" || fail "--list does not show a missing unit: $list"
# A second run starts nothing: both units are done.
CAMPAIGN_RESULTS=$results_dir CAMPAIGN_FLAGS=--reduced BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 \
  --only '^push_r1_(m0|ranking)$' --out "$OUT/campaign" >"$OUT/campaign2.log" 2>&1 || fail "the second campaign run failed"
grep -q "started" "$OUT/campaign2.log" && fail "a done unit ran again: $(cat "$OUT/campaign2.log")"
# A unit a live run holds is not taken by a run beside it; a dead run's claim is.
sleep 600 & holder=$!
mkdir -p "$OUT/campaign/claims/push_r1_regression" && echo "$holder" > "$OUT/campaign/claims/push_r1_regression/owner"
CAMPAIGN_RESULTS=$results_dir CAMPAIGN_FLAGS=--reduced BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 \
  --only '^push_r1_regression$' --out "$OUT/campaign" >"$OUT/campaign3.log" 2>&1 || fail "the run beside a claim failed"
mkdir -p "$OUT/campaign/claims/.new.dead" && echo "$holder" > "$OUT/campaign/claims/.new.dead/owner"
mkdir -p "$OUT/campaign/claims/.new.making"  # a claim being made: no PID yet
kill "$holder"; wait "$holder" 2>/dev/null || true
grep -q "started" "$OUT/campaign3.log" && fail "a run took a unit a live run holds: $(cat "$OUT/campaign3.log")"
[ -d "$OUT/campaign/claims/push_r1_regression" ] || fail "a run removed a live run's claim"
CAMPAIGN_RESULTS=$results_dir BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 --deadline +1 \
  --only '^push_r1_regression$' --out "$OUT/campaign" >"$OUT/campaign4.log" 2>&1 || fail "the run after a dead claim failed"
[ -d "$OUT/campaign/claims/push_r1_regression" ] && fail "a dead run's claim was kept: $(cat "$OUT/campaign4.log")"
[ -d "$OUT/campaign/claims/.new.dead" ] && fail "a dead run's half-made claim was kept"
[ -d "$OUT/campaign/claims/.new.making" ] || fail "a claim being made (no PID yet) was removed"
# The deadline estimate is per method: 20 minutes ahead a lane takes the
# regression unit (14 min) and leaves video_only (27 min).
CAMPAIGN_RESULTS=$results_dir CAMPAIGN_FLAGS=--reduced BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 \
  --deadline +20 --only '^push_r1_(video_only|regression)$' --out "$OUT/campaign" \
  >"$OUT/campaign5.log" 2>&1 || fail "the run with a deadline failed: $(cat "$OUT/campaign5.log")"
grep -q "push_r1_regression finished" "$OUT/campaign5.log" \
  || fail "the lane did not take the unit that fits the deadline: $(cat "$OUT/campaign5.log")"
grep -q "push_r1_video_only started" "$OUT/campaign5.log" \
  && fail "the lane took a unit whose estimate ends after the deadline: $(cat "$OUT/campaign5.log")"
# HH:MM is the next time the clock reads it: one minute ago names tomorrow's
# (about 23 h 59 min ahead), not a past time that would start nothing.
ago=$(date -d '-1 min' +%H:%M)
CAMPAIGN_RESULTS=$results_dir BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 --only '^none$' \
  --deadline "$ago" --out "$OUT/campaign" >"$OUT/campaign6.log" 2>&1 \
  || fail "the run with a deadline of one minute ago failed: $(cat "$OUT/campaign6.log")"
named=$(sed -n 's/^campaign: deadline //p' "$OUT/campaign6.log")
[ "${named#* }" = "$ago" ] && [ $(( $(date -d "$named" +%s) - $(date +%s) )) -gt $(( 23 * 3600 )) ] \
  || fail "a deadline of one minute ago ($ago) did not name tomorrow's: $(cat "$OUT/campaign6.log")"
CAMPAIGN_RESULTS=$results_dir BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --lanes 1 --deadline 25:00 \
  --only '^none$' --out "$OUT/campaign" >"$OUT/campaign7.log" 2>&1 && fail "a deadline of 25:00 was taken"
grep -q "takes HH:MM or +MINUTES" "$OUT/campaign7.log" || fail "no clear error for a bad deadline: $(cat "$OUT/campaign7.log")"
CAMPAIGN_RESULTS=$results_dir BUILD_DIR=$BUILD_DIR bash scripts/campaign.sh --tables >"$OUT/tables.log" 2>&1 \
  || fail "campaign --tables failed: $(cat "$OUT/tables.log")"
for v in "M0" "method ranking"; do
  grep -q "^| push | $v | [0-9.]* |" "$results_dir/comparison/results.md" || fail "no $v row in the campaign's table"
done
grep -q "^| push | method ranking | 1 | -*[0-9.]* | -*[0-9.]* / -*[0-9.]* | [01] of 1 | - |$" "$results_dir/comparison/results.md" \
  || fail "no paired difference to M0 for ranking in the campaign's table"
head -1 "$results_dir/comparison/results.md" | grep -q "^# Campaign tables: comparison" \
  || fail "the campaign's table does not open with its own title (--tables_header)"
grep -q "experiment.sh --tables_only" "$results_dir/comparison/results.md" \
  && fail "the campaign's table names a temporary folder's --tables_only call as its source"
echo "PASS"
