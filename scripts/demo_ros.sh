#!/usr/bin/env bash
# ROS demo of bayes_stereo, headless: builds if needed, writes a stereo bag (a synthetic
# moving-camera sequence plus the Middlebury aloe pair from Debian's opencv-doc), starts its own
# roscore (stopped by PID), plays the bag through bayes_stereo_node under sim time, records the
# outputs and writes to demo_output/: panel_*.png (left | disparity | aleatoric sigma |
# epistemic sigma) and summary.txt / summary.json (frames received/processed/dropped, rate,
# latency, mean sigmas).
#   scripts/demo_ros.sh [--frames N] [--samples T] [--workers W] [--out DIR] [--model SPEC]
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"  # Debian's python for catkin / ROS tools, not a pyenv shim

FRAMES=24 SAMPLES=8 WORKERS=2 OUT="$ROOT/demo_output" MODEL=""
while [ $# -gt 0 ]; do
  case "$1" in
    --frames) FRAMES="$2"; shift 2 ;;
    --samples) SAMPLES="$2"; shift 2 ;;
    --workers) WORKERS="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --model) MODEL="$2"; shift 2 ;;
    *) echo "usage: $0 [--frames N] [--samples T] [--workers W] [--out DIR] [--model SPEC]" >&2; exit 2 ;;
  esac
done

# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
./scripts/setup.sh
ros_workspace
ros_default_model demo_ros

mkdir -p "$OUT"
rm -f "$OUT"/panel_*.png "$OUT"/summary.txt "$OUT"/summary.json
ros_scratch bayes_stereo_demo

# 1. How fast is the core here? It sets the bag's frame rate so the node keeps up (max_pending 1).
CORE_LINE="$("$BIN/bench_core" --model "$MODEL" --size 320x240 --samples "$SAMPLES" --workers "$WORKERS" --frames 3 --warmup 1)"
echo "demo_ros: $CORE_LINE"
CORE_MS="$(sed -n 's/.*ms\/frame mean \([0-9.]*\).*/\1/p' <<<"$CORE_LINE")"
RATE="$(awk -v ms="$CORE_MS" 'BEGIN { r = 1000 / (1.6 * ms); if (r > 10) r = 10; printf "%.3f", r }')"

# 2. The bag: synthetic sequence, then the aloe pair (Middlebury 2006 full size: f = 3740 px,
#    baseline 160 mm), resized to 320 px wide.
ALOE=/usr/share/doc/opencv-doc/examples/data
BAG="$TMP/demo.bag"
MAKE_ARGS=(--out "$BAG" --rate "$RATE" --synthetic "$FRAMES")
if [ -f "$ALOE/aloeL.jpg" ]; then
  MAKE_ARGS+=(--resize 320x277 --fx 3740 --baseline 0.16 --repeat 2 --pair "$ALOE/aloeL.jpg" "$ALOE/aloeR.jpg")
fi
"$BIN/make_bag" "${MAKE_ARGS[@]}"

# 3. Our own roscore on a free port.
ros_start_roscore
rosparam set /use_sim_time true

# 4. The node (parameters from config/default.yaml + overrides) and the recorder.
ros_start_node
rosbag record -O "$TMP/recorded.bag" /stereo/disparity_uncertainty __name:=demo_recorder \
  >"$TMP/record.log" 2>&1 &
REC_PID=$!
PIDS+=($REC_PID)

# 5. Play (waits until the node subscribes, i.e. until the recorder is connected).
echo "demo_ros: playing $(rosbag info -y -k messages "$BAG" 2>/dev/null | head -1) messages at $RATE Hz frames"
rosbag play --clock --hz=1000 --wait-for-subscribers -q "$BAG"
# Let the last frame finish: at most two frame times.
sleep "$(awk -v ms="$CORE_MS" 'BEGIN { printf "%.1f", 2 * ms / 1000 + 1 }')"

kill -INT "$REC_PID"; wait "$REC_PID" || true
kill -INT "$NODE_PID"; wait "$NODE_PID" || true
COUNTERS="$(ros_node_counters)"
echo "demo_ros: node: ${COUNTERS:-no counters logged}"

"$BIN/demo_report" --input "$BAG" --recorded "$TMP/recorded.bag" --out "$OUT" --panels 4 \
  --counters "$COUNTERS" --note "${NOTE:+$NOTE
}bag: $FRAMES synthetic + aloe frames at $RATE Hz, 320 px wide; $CORE_LINE"
echo "demo_ros: wrote $OUT (panel_*.png, summary.txt, summary.json)"
