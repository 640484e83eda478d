#!/usr/bin/env bash
# The main job on the embedded default: disparity + aleatoric/epistemic uncertainty of the
# Middlebury "aloe" pair shipped in Debian's opencv-doc, with the shipped default model.
# Writes demo_output/ (PFM maps, colourised PNGs with colour bars, summary.json, summary.txt).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"
./scripts/setup.sh
./scripts/build.sh
BIN="${BAYES_STEREO_WS:-$ROOT/build/.ws}/devel/lib/bayes_stereo"
DATA=/usr/share/doc/opencv-doc/examples/data
OUT="$ROOT/demo_output"
mkdir -p "$OUT"
MODEL="$ROOT/models/fast_probabilistic_guided_window3.pt"
if [ ! -f "$MODEL" ]; then
  echo "demo: no trained default model at $MODEL; using UNTRAINED random weights" >&2
  MODEL="random:probabilistic:fast"
fi
# aloe is 1282x1110 with disparities up to ~210 px: run the network at 1/4 scale (~320x278,
# within the fast preset's 96 px range); outputs come back at full size in full-size px, fused
# with SGBM's checked disparity of the full-size pair as the node's default does (sgbm_fusion).
"$BIN/infer" --left "$DATA/aloeL.jpg" --right "$DATA/aloeR.jpg" --model "$MODEL" \
  --samples 8 --workers 2 --scale 0.25 --upsampling joint_bilateral --fusion sgbm \
  --gt "$DATA/aloeGT.png" --out "$OUT/aloe" \
  | tee "$OUT/summary.txt"
echo "demo: outputs in $OUT/aloe (disparity.png, aleatoric_std.png, epistemic_std.png, *.pfm, summary.json)" \
  | tee -a "$OUT/summary.txt"
if [ -x "$ROOT/scripts/demo_ros.sh" ] && [ "${BAYES_STEREO_DEMO_ROS:-1}" = 1 ]; then
  "$ROOT/scripts/demo_ros.sh"
fi
