#!/usr/bin/env bash
# Builds the package in an ignored catkin workspace: build/.ws (the repo is linked into src/).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"  # catkin's python must be Debian's, not a pyenv shim
# Hidden folder: roslaunch/rostest walk the package folder (following links) to find resources;
# a visible workspace that links back to the repo would be an endless loop for them.
WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"  # one workspace per concurrent builder
mkdir -p "$WS/src"
[ -L "$WS/src/bayes_stereo" ] || ln -sfn "$ROOT" "$WS/src/bayes_stereo"
cd "$WS"
JOBS="${BAYES_STEREO_JOBS:-$(nproc)}"
LOG="$WS/build.log"
if ! catkin_make -DCMAKE_BUILD_TYPE=Release -DCATKIN_ENABLE_TESTING=ON -j"$JOBS" "$@" >"$LOG" 2>&1; then
  grep -E -A5 "error|Error" "$LOG" | head -80
  echo "build failed (full log: $LOG)" >&2
  exit 1
fi
grep -E "warning:" "$LOG" | sort -u | head -20 || true
