#!/usr/bin/env bash
# scripts/control_loop.sh in its reduced mode: M0 and the default through the
# Train RPC, two loop rounds (planner rollouts uploaded, relabelled by the
# Relabel RPC, M1 and M2 fine-tuned), every reward on the validation seeds,
# the summary; then a second call resumes without running anything again;
# then the outcome phase (M2o) twice, M2o and the ORIL- and Rank2Reward-style
# baselines on the validation seeds; then the
# learner phase (SAC on the dense reward and on M0), twice, and on M0 with
# the confidence penalty (refused: the reduced M0 has no confidence signal);
# before all that, --models and --render_detail.
# Usage: control_loop_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: control_loop_test.sh BUILD_DIR}
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }
# --models: an unknown model is refused before anything starts; --models m0
# trains M0 alone.
if BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --models m0,bogus --out "$OUT/bad" > "$OUT/logb" 2>&1; then
  fail "--models m0,bogus was accepted"
fi
grep -q -- "--models takes m0 and/or default, not bogus" "$OUT/logb" || { cat "$OUT/logb"; fail "--models bogus: no clear error"; }
[ ! -e "$OUT/bad" ] || fail "--models bogus made $OUT/bad"
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase models --models m0 --out "$OUT/m0" > "$OUT/logm" 2>&1 \
  || { tail -n 30 "$OUT/logm"; fail "--phase models --models m0 failed"; }
[ -d "$OUT/m0/models/drawer_open/1" ] || fail "--models m0 did not train M0"
[ ! -e "$OUT/m0/models/drawer_open-labelled" ] || fail "--models m0 trained the default too"
# --render_detail: the folder keeps the detail of its first call; another one
# is refused (its models saw those frames), as is an unknown one.
[ "$(cat "$OUT/m0/render_detail")" = reference ] || fail "the campaign did not record its render detail"
if BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase models --models m0 --render_detail fast \
     --out "$OUT/m0" > "$OUT/logd" 2>&1; then
  fail "--render_detail fast was accepted on a reference campaign"
fi
grep -q "renders at detail reference, not fast" "$OUT/logd" || { cat "$OUT/logd"; fail "--render_detail: no clear error"; }
if BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --render_detail coarse --out "$OUT/badd" > "$OUT/logd" 2>&1; then
  fail "--render_detail coarse was accepted"
fi
grep -q -- "--render_detail is reference or fast" "$OUT/logd" || { cat "$OUT/logd"; fail "--render_detail coarse: no clear error"; }
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --out "$OUT/run" > "$OUT/log" 2>&1 \
  || { tail -n 60 "$OUT/log"; tail -n 30 "$OUT/run/server.log" 2>/dev/null; fail "control_loop.sh failed"; }
M=$OUT/run/models
for v in 1 2 3; do [ -d "$M/drawer_open/$v" ] || fail "version $v of drawer_open (M$((v - 1))) missing"; done
[ -d "$M/drawer_open-labelled/1" ] || fail "the default model is missing"
# Each round relabelled exactly the rollouts its planner wrote.
for k in 1 2; do
  n=$(jq '.episodes | length' "$OUT/run/local/rollouts_r$k/manifest.json")
  [ "$n" = 2 ] || fail "round $k wrote $n rollouts, not 2"
  grep -q "rollouts_r${k}_relabelled" "$OUT/log" || fail "round $k was not relabelled"
done
S=$OUT/run/campaign/summary.md
[ -f "$S" ] || fail "no summary.md"
for r in "served:drawer_open@1" "served:drawer_open@2" "served:drawer_open@3" \
         "served:drawer_open-labelled@1" "| dense |" "| sparse |"; do
  grep -q -- "$r" "$S" || fail "summary has no row for $r"
done
records=$(find "$OUT/run/campaign/episodes/validation" -name 'planner-*.json' | wc -l)
[ "$records" = 12 ] || fail "$records validation planner records, not 12 (6 rewards x 2 seeds)"
experts=$(find "$OUT/run/campaign/episodes/validation" -name 'expert-*.json' | wc -l)
[ "$experts" = 8 ] || fail "$experts expert reference records, not 8 (4 served rewards x 2 seeds)"
# Resuming: nothing is trained, relabelled or planned again.
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --out "$OUT/run" > "$OUT/log2" 2>&1 \
  || { tail -n 30 "$OUT/log2"; fail "the second call failed"; }
if grep -q "Train RPC\|Relabel RPC" "$OUT/log2"; then fail "the second call trained or relabelled again"; fi
grep -q "(0 run now" "$OUT/log2" || fail "the second call planned episodes again"
if grep "run now" "$OUT/log2" | grep -qv "(0 run now"; then fail "some episodes ran again"; fi
# The outcome phase: round 2's rollouts relabelled by M1 with their recorded
# outcome (none of these short episodes succeeds, so every relabelled rollout
# has a failure phase), M2o = version 4 fine-tuned from M1, then planned with;
# a second call trains and relabels nothing.
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase outcome --out "$OUT/run" > "$OUT/log5" 2>&1 \
  || { tail -n 30 "$OUT/log5"; fail "the outcome phase failed"; }
[ -d "$M/drawer_open/4" ] || fail "version 4 of drawer_open (M2o) missing"
grep -q "failure rule cursor+outcome" "$OUT/log5" || fail "the outcome phase did not relabel with cursor+outcome"
R=$OUT/run/data/rollouts_r2_relabelled_cursor_outcome
[ -f "$R/manifest.json" ] || fail "no outcome-relabelled dataset"
rolled=0
for e in "$R"/ep_*/episode.json; do
  [ "$(jq -r .source "$e")" = relabelled ] || continue
  rolled=$((rolled + 1))
  [ "$(jq -r .success "$e")" = false ] || fail "$e: a reduced rollout succeeded"
  [ "$(jq -r .failed_from "$e")" -ge 0 ] || fail "$e: an unsuccessful rollout relabelled without a failure phase"
done
[ "$rolled" = 2 ] || fail "$rolled outcome-relabelled rollouts, not 2"
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase outcome --out "$OUT/run" > "$OUT/log6" 2>&1 \
  || { tail -n 30 "$OUT/log6"; fail "the second outcome call failed"; }
if grep -q "Train RPC\|Relabel RPC" "$OUT/log6"; then fail "the second outcome call trained or relabelled again"; fi
# M2o and the two baselines (trained on first use) on the validation seeds.
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase eval --rewards m2o,oril,rank2reward,ranking \
  --out "$OUT/run" > "$OUT/log7" 2>&1 || { tail -n 30 "$OUT/log7"; fail "planning with m2o and the baselines failed"; }
for r in "served:drawer_open@4" "served:drawer_open-oril@1" "served:drawer_open-rank2reward@1" \
         "served:drawer_open-ranking@1"; do
  grep -q -- "$r" "$S" || fail "summary has no row for $r"
done
[ "$(jq -r .training.method "$M/drawer_open-oril/1/manifest.json")" = discriminator ] || fail "oril is not a discriminator"
[ "$(jq -r .training.method "$M/drawer_open-rank2reward/1/manifest.json")" = rank2reward ] || fail "rank2reward is not a rank2reward model"
[ "$(jq -r .training.method "$M/drawer_open-ranking/1/manifest.json")" = ranking ] || fail "ranking is not a ranking model"
# The learner phase: SAC on the dense reward and on M0 (served), the learner
# table and the curves in the summary; a second call resumes from the
# checkpoints without training again.
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase learn --out "$OUT/run" > "$OUT/log3" 2>&1 \
  || { tail -n 30 "$OUT/log3"; fail "the learn phase failed"; }
for r in dense served-drawer_open-1; do
  c=$OUT/run/campaign/learn/drawer_open/$r/seed-0/learning_curve.csv
  [ -f "$c" ] || fail "no learning curve for $r"
  last=$(tail -n 1 "$c" | cut -d, -f1)
  [ "$last" = 40 ] || fail "the $r curve ends at step $last, not 40"
done
grep -q "### Learner (SAC): drawer_open" "$S" || fail "summary has no learner table"
grep -q "| served-drawer_open-1 | 1 |" "$S" || fail "the learner table has no M0 row"
[ -s "$OUT/run/campaign/learn/drawer_open/learning_curves.png" ] || fail "no learning_curves.png"
BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase learn --out "$OUT/run" > "$OUT/log4" 2>&1 \
  || { tail -n 30 "$OUT/log4"; fail "the second learn call failed"; }
[ "$(grep -c "resumed from 40" "$OUT/log4")" = 2 ] || { cat "$OUT/log4"; fail "the second learn call did not resume both runs at their end"; }
# --confidence_penalty reaches the learner: the reduced M0 has no confidence
# references (its 12-step experts never finish, so the suite labels every
# step failed and no window is left to fit them on), and the penalised run is
# refused with the reason; control_test covers the penalty itself.
if BUILD_DIR=$BUILD_DIR bash scripts/control_loop.sh --reduced --phase learn --learn_rewards m0 --confidence_penalty 1 \
  --out "$OUT/run" > "$OUT/log8" 2>&1; then
  fail "the penalised learner ran on a model without the confidence signal"
fi
grep -q "FAILED_PRECONDITION: confidence_penalty needs a model with the confidence signal" "$OUT/log8" \
  || { tail -n 20 "$OUT/log8"; fail "the penalised learner was not refused with the reason"; }
echo "PASS"
