#!/usr/bin/env bash
# The experiment runner on Meta-World (scripts/experiment.sh --suite
# metaworld) in its reduced mode, with the paper's protocol (M0 on experts
# alone, a relabel round on unlabelled rollouts) and the ORIL- and
# Rank2Reward-style baselines: every row must have numbers, the evaluation
# rollouts must be perturbed only in the held-out modes and noise level, the
# training and loop rollouts only in the training ones, and the data sets must
# come from the cache the second time. Exits 77 (skipped) without the
# Meta-World extra (.venv-metaworld). Usage: metaworld_experiment_test.sh BUILD_DIR
set -euo pipefail
cd "$(dirname "$0")/../.."
BUILD_DIR=${1:?usage: metaworld_experiment_test.sh BUILD_DIR}
if [ ! -x .venv-metaworld/bin/python ]; then
  echo "SKIP: no .venv-metaworld (scripts/install-deps.sh --metaworld makes it)"
  exit 77
fi
OUT=$(mktemp -d)
trap 'rm -rf "$OUT"' EXIT
fail() { echo "FAIL: $*"; exit 1; }
export MW_MAX_STEPS=40

if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --suite metaworld --variants --out "$OUT/variants" \
     >"$OUT/variants.log" 2>&1; then
  fail "--variants was accepted with --suite metaworld"
fi
grep -q "variants" "$OUT/variants.log" || fail "no --variants message: $(cat "$OUT/variants.log")"
if BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --suite robosuite --out "$OUT/suite" >"$OUT/suite.log" 2>&1; then
  fail "an unknown --suite was accepted"
fi

# The paper's protocol: M0 on experts alone, then a relabel round.
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --suite metaworld --reduced --tasks push --suboptimal 0 \
  --loop 2 --out "$OUT/paper" --data_cache "$OUT/cache" >"$OUT/paper.log" 2>&1 \
  || { tail -n 40 "$OUT/paper.log"; tail -n 40 "$OUT/paper/log.txt" 2>/dev/null; fail "the paper's protocol failed"; }
results=$OUT/paper/results.md
grep -q "^| push | M0 | [0-9.]* | [0-9.]* |" "$results" || fail "no M0 row with numbers: $(cat "$results")"
grep -q "^| push | M1 | [0-9.]* |" "$results" || fail "no M1 row (relabel round)"
grep -q "^| push | M0 | 2 |" "$results" || fail "no relabelling row for M0"
grep -q -- "--suite metaworld --tasks push" "$results" || fail "the command line misses --suite"
[ "$(jq -c .architecture.cameras "$OUT/paper/push/r0/m0/manifest.json")" = '["corner"]' ] \
  || fail "M0 was not trained on the corner camera"
side() { jq -r "$2" "$OUT/paper/push/r0/$1/metaworld_episodes.jsonl" | sort -u | tr '\n' ' '; }
[ "$(find "$OUT/paper/push/r0/train" -name episode.json | wc -l)" = 4 ] || fail "M0's data is not experts alone"
[ "$(side train .policy)" = "expert " ] || fail "M0's training set has $(side train .policy)"
for mode in $(side rollouts 'select(.policy != "expert") | .mode'); do
  [[ ",noise,stop,back," == *",$mode,"* ]] || fail "a loop rollout was perturbed with $mode"
done
for mode in $(side eval 'select(.policy != "expert") | .mode'); do
  [[ ",stop_retreat,wrong_target,random,noise," == *",$mode,"* ]] || fail "an evaluation rollout was perturbed with $mode"
done
for level in $(side eval 'select(.policy != "expert" and .mode == "noise") | .noise_level'); do
  [ "$level" = 1 ] || [ "$level" = 1.0 ] || fail "an evaluation rollout has noise level $level"
done
for level in $(side rollouts 'select(.policy != "expert" and .mode == "noise") | .noise_level'); do
  [ "$level" != 1 ] && [ "$level" != 1.0 ] || fail "a loop rollout has the held-out noise level"
done

# Ours (labelled failures) and the baselines, on the same data; the evaluation
# set comes from the cache.
BUILD_DIR=$BUILD_DIR bash scripts/experiment.sh --suite metaworld --reduced --tasks push \
  --methods discriminator,rank2reward --out "$OUT/ours" --data_cache "$OUT/cache" >"$OUT/ours.log" 2>&1 \
  || { tail -n 40 "$OUT/ours.log"; tail -n 40 "$OUT/ours/log.txt" 2>/dev/null; fail "ours and the baselines failed"; }
results=$OUT/ours/results.md
grep -q "^| push | M0 | [0-9.]* | [0-9.]* |" "$results" || fail "no M0 row: $(cat "$results")"
for m in discriminator rank2reward; do
  grep -q "^| push | method $m | [0-9.]* |" "$results" || fail "no row for --methods $m"
  [ "$(jq -r .training.method "$OUT/ours/push/r0/m_$m/manifest.json")" = "$m" ] || fail "m_$m is not a $m model"
done
grep -q "data set $OUT/ours/push/r0/eval copied from the cache" "$OUT/ours/log.txt" \
  || fail "the evaluation set was generated again instead of copied from the cache"
echo "PASS"
