#!/usr/bin/env bash
# ASan + UBSan build of the core, the tools and the core tests in its own workspace
# (build/.ws_sanitize, or BAYES_STEREO_SANITIZE_WS), then the core gtests and the fuzz corpus
# under it. About 25 minutes on a 2-core machine, so not in ./scripts/test.sh: run it before
# submitting any change to the checkpoint loader, the estimator or a file reader.
#
# scripts/sanitize.sh [GTEST_FILTER [FUZZ_FILTER]]   e.g. scripts/sanitize.sh 'UntrustedInput*:Checkpoint*' ck_
# Exits non-zero on any sanitizer report or test failure.
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"  # catkin's python must be Debian's, not a pyenv shim
WS="${BAYES_STEREO_SANITIZE_WS:-$ROOT/build/.ws_sanitize}"
JOBS="${BAYES_STEREO_JOBS:-$(nproc)}"
GTEST_FILTER="${1:-*}"
FUZZ_FILTER="${2:-}"
mkdir -p "$WS/src"
[ -L "$WS/src/bayes_stereo" ] || ln -sfn "$ROOT" "$WS/src/bayes_stereo"
SAN="-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined"
LOG="$WS/build.log"
(
  cd "$WS" &&
    catkin_make -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCATKIN_ENABLE_TESTING=ON \
      -DCMAKE_CXX_FLAGS="$SAN" -DCMAKE_EXE_LINKER_FLAGS="$SAN" -DCMAKE_SHARED_LINKER_FLAGS="$SAN" \
      -j"$JOBS" bayes_stereo_runtime bayes_stereo_lab bayes_stereo_core_tests bayes_stereo_infer bayes_stereo_evaluate \
      bayes_stereo_benchmark bayes_stereo_make_synthetic bayes_stereo_calibrate bayes_stereo_train \
      bayes_stereo_adapt
) >"$LOG" 2>&1 || {
  grep -E -A5 "error|Error" "$LOG" | head -60
  echo "sanitize: build failed (full log: $LOG)" >&2
  exit 1
}
BIN="$WS/devel/lib/bayes_stereo"
# LibTorch and OpenBLAS are not instrumented: leaks inside them are not ours (detect_leaks=0);
# every other ASan/UBSan report aborts the process with a non-zero exit.
export ASAN_OPTIONS="detect_leaks=0:abort_on_error=1:allocator_may_return_null=1:${ASAN_OPTIONS:-}"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:${UBSAN_OPTIONS:-}"
export OPENBLAS_NUM_THREADS=1
status=0
echo "sanitize: core gtests (filter '$GTEST_FILTER')"
"$BIN/bayes_stereo_core_tests" --gtest_brief=1 --gtest_filter="$GTEST_FILTER" \
  >"$WS/core_tests.log" 2>&1 || status=1
tail -3 "$WS/core_tests.log"
grep -E "ERROR: AddressSanitizer|runtime error:" "$WS/core_tests.log" | head && status=1
echo "sanitize: fuzz corpus (filter '$FUZZ_FILTER'; no address-space cap under ASan)"
BAYES_FUZZ_NO_MEM_CAP=1 BAYES_FUZZ_TIMEOUT=300 test/fuzz/fuzz_corpus.sh "$BIN" "$FUZZ_FILTER" \
  >"$WS/fuzz.log" 2>&1 || status=1
tail -2 "$WS/fuzz.log"
grep -E "ERROR: AddressSanitizer|runtime error:" "$WS/fuzz.log" | head && status=1
[ "$status" -eq 0 ] && echo "sanitize: clean" || echo "sanitize: FAILED (logs in $WS)"
exit "$status"
