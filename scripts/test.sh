#!/usr/bin/env bash
# Builds bayes_stereo and runs every test: the suites registered with catkin (cmake/tests.cmake:
# the core gtests without roscore, the fuzz corpus, the CLI contract, the structure check, the
# rostests and the rviz screenshot), through `catkin_make run_tests`, one after the other.
# Prints one line per suite and a summary (scripts/test_summary.py, from the JUnit results that
# `catkin_test_results` also reads) and exits non-zero on any failure.
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"  # pyenv's python3 must not shadow Debian's for catkin/rostest
./scripts/setup.sh || { echo "setup failed"; exit 1; }
./scripts/build.sh || { echo "build failed"; exit 1; }
WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
export BAYES_STEREO_WS="$WS"
RESULTS="$WS/build/test_results"
LOG="$WS/run_tests.log"
rm -rf "$RESULTS/bayes_stereo"
t0=$SECONDS
# catkin's profile hooks read unset variables (ROS_DISTRO, ROS_MASTER_URI): not under set -u
set +u
# shellcheck disable=SC1091
source "$WS/devel/setup.bash"
# Progress: each suite's name as it starts.
(cd "$WS" && catkin_make -j1 run_tests 2>&1) | tee "$LOG" |
  sed -un 's|^-- run_tests.py: verify result ".*/bayes_stereo/\(.*\)\.xml"$|done \1|p'
echo "all suites in $((SECONDS - t0)) s (log: $LOG)"
echo
python3 "$ROOT/scripts/test_summary.py" "$RESULTS/bayes_stereo"
rc=$?
catkin_test_results "$RESULTS" | tail -1
exit $rc
