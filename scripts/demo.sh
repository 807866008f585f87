#!/usr/bin/env bash
# The main job, end to end on the embedded default (a conv encoder trained
# from scratch, hashed-text subtask embeddings): install dependencies, build,
# make demonstration data, train a REDS model, evaluate it on held-out expert
# and suboptimal episodes, and plot the reward of one episode of each.
#
# Environment knobs: OUT (output folder, default demo-out), STEPS (training
# steps, default 400), SKIP_INSTALL=1, SKIP_BUILD=1.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-demo-out}
STEPS=${STEPS:-400}
[ "${SKIP_INSTALL:-0}" = 1 ] || bash scripts/install-deps.sh
[ "${SKIP_BUILD:-0}" = 1 ] || bash scripts/build.sh
REDS=build/model/reds

rm -rf "$OUT"
mkdir -p "$OUT"
echo "== demonstration data (synthetic_push: reach, push, hold)"
$REDS synth --out "$OUT/train" --episodes 40 --seed 1
$REDS synth --out "$OUT/train" --episodes 10 --seed 10000 --suboptimal
$REDS synth --out "$OUT/test" --episodes 10 --seed 20000
$REDS synth --out "$OUT/test" --episodes 10 --seed 30000 --suboptimal

echo "== training ($STEPS steps, quick preset)"
$REDS train --data "$OUT/train" --out "$OUT/model" --preset quick --steps "$STEPS" --log_every 25

echo "== evaluation on held-out episodes"
$REDS eval --model "$OUT/model" --data "$OUT/test" | tee "$OUT/eval.txt"
echo "-- with the monotonic subtask cursor"
$REDS eval --model "$OUT/model" --data "$OUT/test" --monotonic | tee -a "$OUT/eval.txt"

echo "== reward plots"
$REDS score --model "$OUT/model" --episode "$OUT/test/ep_000000" \
  --csv "$OUT/expert.csv" --plot "$OUT/expert.png"
$REDS score --model "$OUT/model" --episode "$OUT/test/ep_000010" \
  --csv "$OUT/suboptimal.csv" --plot "$OUT/suboptimal.png"
echo "done: $OUT/eval.txt, $OUT/expert.png, $OUT/suboptimal.png"
