#!/usr/bin/env bash
# Builds bayes_stereo and runs every test: the core gtests (no roscore) and the rostests.
# Prints a summary and exits non-zero on any failure.
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"  # pyenv's python3 must not shadow Debian's for catkin/rostest
./scripts/setup.sh || { echo "setup failed"; exit 1; }
./scripts/build.sh || { echo "build failed"; exit 1; }
WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
BIN="$WS/devel/lib/bayes_stereo"
LOGDIR="$WS/test_logs"
mkdir -p "$LOGDIR"
passed=0
failed=0
failures=()

run() {  # name, command...
  local name="$1"
  shift
  local t0=$SECONDS
  # rostest --text can exit 0 although the gtest inside it failed: read the log as well
  if "$@" >"$LOGDIR/$name.log" 2>&1 && ! grep -qE '^\[  FAILED  \]|^FAILURE|^FAILED \(|^FAIL: |^ERROR: ' "$LOGDIR/$name.log"; then
    passed=$((passed + 1))
    echo "PASS $name ($((SECONDS - t0)) s)"
  else
    failed=$((failed + 1))
    failures+=("$name")
    echo "FAIL $name ($((SECONDS - t0)) s) -- log: $LOGDIR/$name.log"
    tail -40 "$LOGDIR/$name.log"
  fi
}

# Core gtests: each test is its own line in the log; count them individually.
if "$BIN/bayes_stereo_core_tests" --gtest_brief=1 >"$LOGDIR/core_tests.log" 2>&1; then core_ok=1; else core_ok=0; fi
core_pass=$(sed -n 's/^\[  PASSED  \] \([0-9]*\) tests\?\..*/\1/p' "$LOGDIR/core_tests.log" | tail -1)
core_fail=$(sed -n 's/^\[  FAILED  \] \([0-9]*\) tests\?, listed below.*/\1/p' "$LOGDIR/core_tests.log" | tail -1)
core_pass=${core_pass:-0}
core_fail=${core_fail:-0}
[ "$core_ok" -eq 1 ] || [ "$core_fail" -gt 0 ] || core_fail=1  # crashed before its summary
grep -E '^\[  FAILED  \]|Failure|error' "$LOGDIR/core_tests.log" | head -40
summary=$(grep -E '^\[  PASSED  \]|^\[==========\]' "$LOGDIR/core_tests.log" | tail -2)
echo "core gtests: $summary"
if [ "$core_ok" -eq 1 ]; then
  passed=$((passed + 1))
else
  failed=$((failed + 1))
  failures+=("core_tests")
fi

# Fuzz corpus: malformed files and flags through the tools, each case its own test.
failed_before=$failed
run fuzz_corpus test/fuzz/fuzz_corpus.sh "$BIN"
fuzz_ok=$((failed == failed_before ? 1 : 0))
fuzz_pass=$(sed -n 's/^fuzz corpus: \([0-9]*\) passed, \([0-9]*\) failed$/\1/p' "$LOGDIR/fuzz_corpus.log")
fuzz_fail=$(sed -n 's/^fuzz corpus: \([0-9]*\) passed, \([0-9]*\) failed$/\2/p' "$LOGDIR/fuzz_corpus.log")
fuzz_pass=${fuzz_pass:-0}
fuzz_fail=${fuzz_fail:-0}
[ "$fuzz_ok" -eq 1 ] || [ "$fuzz_fail" -gt 0 ] || fuzz_fail=1  # died before its summary
echo "fuzz corpus: ${fuzz_pass} passed, ${fuzz_fail} failed"

# rostests (each starts its own roscore on a private port)
if compgen -G "test/ros/*.test" >/dev/null; then
  # catkin's profile hooks read unset variables (ROS_DISTRO, ROS_MASTER_URI): not under set -u
  set +u
  # shellcheck disable=SC1091
  source "$WS/devel/setup.bash"
  # Every tool's --help / unknown flag / malformed number contract (the ROS tools need
  # the environment above), and the house rules (function length, header/implementation names,
  # the node and the nodelet linking the runtime library only).
  run cli_contract test/cli/cli_contract.sh "$BIN"
  run structure python3 scripts/check_structure.py "$WS/devel/lib"
  for t in test/ros/*.test; do
    run "rostest_$(basename "$t" .test)" rostest --text bayes_stereo "$(basename "$t")"
  done
  # rviz with the shipped config under Xvfb while EuRoC frames play; screenshot in build/rviz/
  run rviz_screenshot "$ROOT/scripts/test_rviz.sh"
fi

echo
echo "suites: ${passed} passed, ${failed} failed (core gtests ${core_pass} passed, ${core_fail} failed;" \
  "fuzz cases ${fuzz_pass} passed, ${fuzz_fail} failed)"
# Individual tests: every core gtest, every fuzz case, plus every rostest file.
echo "tests: $((core_pass + fuzz_pass + passed - core_ok - fuzz_ok)) passed," \
  "$((core_fail + fuzz_fail + failed - (1 - core_ok) - (1 - fuzz_ok))) failed"
[ "$failed" -eq 0 ] || { echo "failed: ${failures[*]}"; exit 1; }
