#!/usr/bin/env bash
# Regenerates docs/benchmarks.md with `benchmark --write` (the tool refuses a page it did not
# write): the default model at 320x240 and 640x480, one forward, propagation and MC T=8 on 2
# workers, SGBM as the anchor, the training step, the peak RSS of T=2 and T=50 at 640x480, and
# the per-stage profile of each frame row (`--profile`).
# Run it on a quiet machine; the page names the commit, the date and the CPU.
#
# Knobs (environment): BAYES_STEREO_BIN (tool folder), MODEL (default: config/default.yaml's),
# SIZES (320x240,640x480), REPEATS (5).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
BIN="${BAYES_STEREO_BIN:-$ROOT/build/.ws/devel/lib/bayes_stereo}"
MODEL="${MODEL:-$ROOT/$(sed -n 's/^model: *\([^ #]*\).*/\1/p' "$ROOT/config/default.yaml")}"
SIZES="${SIZES:-320x240,640x480}"
REPEATS="${REPEATS:-5}"
cd "$ROOT"
BAYES_STEREO_COMMIT="$(git rev-parse --short HEAD 2>/dev/null || true)" \
  "$BIN/benchmark" --model "${MODEL#"$ROOT/"}" --sizes "$SIZES" --samples 8 --workers 2 \
  --uncertainty-mode mc,propagation --repeats "$REPEATS" --train-steps 5 --profile \
  --write docs/benchmarks.md
