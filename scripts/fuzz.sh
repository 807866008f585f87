#!/usr/bin/env bash
# Builds the libFuzzer targets of tests/fuzz with clang, ASan and UBSan (in
# build-fuzz/) and runs them on the repository's seed corpora.
#
# Usage: scripts/fuzz.sh [--seconds N] [--regression] [TARGET...]
#   --seconds N    run each target N seconds (default 60), growing a working
#                  corpus in out/fuzz/corpus/TARGET from tests/fuzz/corpus/TARGET
#   --regression   only replay the repository corpus (every seed and every
#                  past crash kept there) once: the short form run by CI
#   TARGET         fuzz_frames fuzz_manifest fuzz_episode fuzz_labels
#                  fuzz_tokenizer fuzz_tokens fuzz_score_protocol fuzz_upload
#                  (default: all)
# A crash, leak, sanitizer report or timeout stops the target, leaves the
# input in out/fuzz/TARGET-crash-* and fails the script. Keep a fixed crash
# as a regression case: copy its input into tests/fuzz/corpus/TARGET/.
# Needs clang and libFuzzer (scripts/install-deps.sh --fuzz).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SECONDS_PER_TARGET=60
REGRESSION=0
TARGETS=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --seconds) SECONDS_PER_TARGET=${2:?}; shift 2 ;;
    --regression) REGRESSION=1; shift ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) TARGETS+=("$1"); shift ;;
  esac
done
[[ ${#TARGETS[@]} -gt 0 ]] || TARGETS=(fuzz_frames fuzz_manifest fuzz_episode fuzz_labels fuzz_tokenizer fuzz_tokens fuzz_score_protocol fuzz_upload)
command -v clang++ > /dev/null || { echo "fuzz.sh: no clang++ (bash scripts/install-deps.sh --fuzz)"; exit 2; }

BUILD_DIR=${BUILD_DIR:-build-fuzz}
CC=clang CXX=clang++ cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DREDS_FUZZ=ON -DREDS_SANITIZE=address,undefined,fuzzer-no-link \
  -DREDS_BUILD_TESTS=OFF -DREDS_BUILD_BENCHMARKS=OFF -DREDS_BUILD_SIM=OFF > /dev/null
ninja -C "$BUILD_DIR" -j "${JOBS:-$(nproc)}" "${TARGETS[@]}"

export ASAN_OPTIONS="halt_on_error=1:detect_leaks=1"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:suppressions=$ROOT/tests/sanitizers/ubsan.supp"
export LSAN_OPTIONS="suppressions=$ROOT/tests/sanitizers/lsan.supp"
mkdir -p out/fuzz
printf '| target | executions | corpus | seconds | result |\n|---|---|---|---|---|\n' > out/fuzz/summary.md
failed=0
for t in "${TARGETS[@]}"; do
  seeds=$ROOT/tests/fuzz/corpus/$t
  log=out/fuzz/$t.log
  if [[ $REGRESSION == 1 ]]; then
    args=(-runs=0 "$seeds")
  else
    work=out/fuzz/corpus/$t
    mkdir -p "$work"
    args=(-max_total_time="$SECONDS_PER_TARGET" -timeout=10 -rss_limit_mb=4096 -print_final_stats=1 "$work" "$seeds")
  fi
  start=$(date +%s)
  if "$BUILD_DIR/tests/fuzz/$t" -artifact_prefix="out/fuzz/$t-" "${args[@]}" > "$log" 2>&1; then
    result=ok
  else
    result="FAILED (see $log)"
    failed=1
    tail -n 40 "$log"
  fi
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || true)
  [[ -n $execs ]] || execs=$(grep -o 'Done [0-9]* runs' "$log" | grep -o '[0-9]*' | tail -n 1 || true)
  corpus=$(grep -o 'corp: [0-9]*' "$log" | tail -n 1 | grep -o '[0-9]*' || true)
  printf '| %s | %s | %s | %s | %s |\n' "$t" "${execs:-?}" "${corpus:-?}" $(( $(date +%s) - start )) "$result" \
    | tee -a out/fuzz/summary.md
done
exit $failed
