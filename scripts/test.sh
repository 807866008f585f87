#!/usr/bin/env bash
# Builds everything and runs every test registered with CTest.
#
# Usage: scripts/test.sh [--sanitize LIST [--short]] [ctest args...]
#   --sanitize LIST  address,undefined or thread: builds into build-<LIST>
#                    with -fsanitize=LIST (every project target; Debian's
#                    libraries are not instrumented) and runs the whole
#                    suite under it with the runtime options and
#                    suppressions of tests/sanitizers/. Any report fails the
#                    test it happens in. docs/RELIABILITY.md records runs.
#   --short          with --sanitize: build and run only the unit tests of the
#                    LibTorch-free libraries (datasets, options, metrics, relabelling,
#                    calibration, files, plots, tokenizer, server core, version
#                    registry, batcher, sessions, jobs, frames; SHORT_TESTS
#                    below): the form CI runs
# Environment: BUILD_DIR, JOBS, TEST_TIMEOUT (seconds per test; default 600,
# 2400 under a sanitizer).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
SANITIZE=""
SHORT=0
CTEST_ARGS=()
# The unit-test executables of --short: none links LibTorch, so a cold build
# takes minutes, not the full sanitizer build's 35-55.
SHORT_TESTS=(dataset_test options_test reward_metrics_test cursor_test calibration_test confidence_test sampling_test
             file_util_test plot_test synthetic_test clip_tokenizer_test server_core_test
             version_registry_test frames_test)
while [[ $# -gt 0 ]]; do
  case $1 in
    --sanitize) SANITIZE=${2:?--sanitize needs a list, e.g. address,undefined}; shift 2 ;;
    --sanitize=*) SANITIZE=${1#--sanitize=}; shift ;;
    --short) SHORT=1; shift ;;
    *) CTEST_ARGS+=("$1"); shift ;;
  esac
done

if [[ -z $SANITIZE ]]; then
  [[ $SHORT == 0 ]] || { echo "test.sh: --short goes with --sanitize" >&2; exit 2; }
  bash scripts/build.sh
  cd "${BUILD_DIR:-build}"
  ctest --output-on-failure -j "${JOBS:-$(nproc)}" --timeout "${TEST_TIMEOUT:-600}" "${CTEST_ARGS[@]}"
  exit
fi

case $SANITIZE in
  address|undefined|address,undefined|undefined,address|thread) ;;
  *) echo "test.sh: --sanitize takes address, undefined, address,undefined or thread (got '$SANITIZE')" >&2
     exit 2 ;;
esac
SUPP=$ROOT/tests/sanitizers
export BUILD_DIR=${BUILD_DIR:-build-${SANITIZE//,/-}}
echo "test.sh: sanitizer build '$SANITIZE' in $BUILD_DIR$([[ $SHORT == 1 ]] && echo ", short form")"
if [[ $SHORT == 1 ]]; then
  export BUILD_TARGETS="${SHORT_TESTS[*]}"
  CTEST_ARGS=(-L "^($(IFS='|'; echo "${SHORT_TESTS[*]}"))\$" "${CTEST_ARGS[@]}")
fi
bash scripts/build.sh -DREDS_SANITIZE="$SANITIZE" -DREDS_BUILD_BENCHMARKS=OFF
# Reports fail the process (halt_on_error); stacks symbolised; the
# suppressions name only frames inside the uninstrumented Debian libraries.
export ASAN_OPTIONS="halt_on_error=1:detect_leaks=1:strict_string_checks=1:check_initialization_order=1:detect_stack_use_after_return=1"
export LSAN_OPTIONS="suppressions=$SUPP/lsan.supp:print_suppressions=0"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:suppressions=$SUPP/ubsan.supp"
# ignore_noninstrumented_modules: what Debian's uninstrumented libraries do
# through intercepted calls (memcpy, epoll, their own pthread locks) is not
# checked; their synchronisation still counts. history_size=7: the longest
# access history, so that the stack of an OpenMP worker can be restored (and
# matched by the libgomp suppression).
export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:suppressions=$SUPP/tsan.supp:report_signal_unsafe=0:ignore_noninstrumented_modules=1:history_size=7"
# Sanitizer runtimes and the scripts' own subprocesses see the same options.
export REDS_SANITIZER_BUILD=$SANITIZE
cd "$BUILD_DIR"
ctest --output-on-failure -j "${JOBS:-$(nproc)}" --timeout "${TEST_TIMEOUT:-2400}" "${CTEST_ARGS[@]}"
