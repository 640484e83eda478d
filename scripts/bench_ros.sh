#!/usr/bin/env bash
# ROS overhead benchmark (not a test): the core estimator alone (bench_core) next to
# bayes_stereo_node fed from a bag (wall clock, no sim time), same input size, model, T and
# workers, in the same run.
#   saturated: the bag runs at 2x the core's rate (max_pending 1 drops the surplus): output rate
#   paced:     the bag runs at 0.5x the core's rate: latency from arrival at the node to publish
# The machine is shared, so the core's speed drifts between runs: the overhead is computed against
# the core time the node measured for the same frames (inference_ms of each bundle), and also
# shown against bench_core. Target: ROS overhead <= 10%.
#   scripts/bench_ros.sh [--model SPEC] [--size 320x240] [--samples 8] [--workers 2] [--frames 30]
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
cd "$ROOT"
export PATH="/usr/bin:$PATH"

MODEL="" SIZE=320x240 SAMPLES=8 WORKERS=2 FRAMES=30
while [ $# -gt 0 ]; do
  case "$1" in
    --model) MODEL="$2"; shift 2 ;;
    --size) SIZE="$2"; shift 2 ;;
    --samples) SAMPLES="$2"; shift 2 ;;
    --workers) WORKERS="$2"; shift 2 ;;
    --frames) FRAMES="$2"; shift 2 ;;
    *) echo "usage: $0 [--model SPEC] [--size WxH] [--samples T] [--workers W] [--frames N]" >&2; exit 2 ;;
  esac
done
# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
ros_workspace
ros_default_model bench_ros
ros_scratch bayes_stereo_bench

CORE_LINE="$("$BIN/bench_core" --model "$MODEL" --size "$SIZE" --samples "$SAMPLES" --workers "$WORKERS" --frames 10)"
echo "$CORE_LINE"
CORE_MS="$(sed -n 's/.*median \([0-9.]*\).*/\1/p' <<<"$CORE_LINE")"
CORE_HZ="$(awk -v ms="$CORE_MS" 'BEGIN { printf "%.4f", 1000 / ms }')"

ros_start_roscore
ros_start_node

run() {  # name, bag rate (Hz)
  local name="$1" rate="$2"
  "$BIN/make_bag" --out "$TMP/$name.bag" --rate "$rate" --size "$SIZE" --synthetic "$FRAMES" >/dev/null
  rosbag record -O "$TMP/$name.rec.bag" /stereo/disparity_uncertainty __name:=rec_$name >"$TMP/$name.rec.log" 2>&1 &
  local rec=$!
  rosbag play --wait-for-subscribers -q "$TMP/$name.bag"
  sleep "$(awk -v ms="$CORE_MS" 'BEGIN { printf "%.1f", 2 * ms / 1000 + 1 }')"
  kill -INT "$rec"; wait "$rec" || true
  "$BIN/demo_report" --input "$TMP/$name.bag" --recorded "$TMP/$name.rec.bag" --out "$TMP" --panels 0 \
    >"$TMP/$name.txt"
  grep -E "outputs recorded|output rate|node latency|core inference" "$TMP/$name.txt" | sed "s/^/  $name: /"
}
echo "saturated run: bag at 2x the core rate, $FRAMES frames"
run saturated "$(awk -v hz="$CORE_HZ" 'BEGIN { printf "%.4f", 2 * hz }')"
echo "paced run: bag at 0.5x the core rate, $FRAMES frames"
run paced "$(awk -v hz="$CORE_HZ" 'BEGIN { printf "%.4f", 0.5 * hz }')"
kill -INT "$NODE_PID"; wait "$NODE_PID" || true
echo "node counters: $(ros_node_counters)"

RATE="$(sed -n 's/.*output rate: \([0-9.]*\).*/\1/p' "$TMP/saturated.txt")"
SAT_INF="$(sed -n 's/.*core inference in the node: mean \([0-9.]*\) ms.*/\1/p' "$TMP/saturated.txt")"
LAT="$(sed -n 's/.*arrival->publish (wall): mean [0-9.]* ms, median \([0-9.]*\) ms.*/\1/p' "$TMP/paced.txt")"
PACED_INF="$(sed -n 's/.*core inference in the node: mean [0-9.]* ms\/frame, median \([0-9.]*\) ms.*/\1/p' "$TMP/paced.txt")"
awk -v core_ms="$CORE_MS" -v rate="$RATE" -v sat_inf="$SAT_INF" -v lat="$LAT" -v paced_inf="$PACED_INF" \
    -v size="$SIZE" -v t="$SAMPLES" -v w="$WORKERS" 'BEGIN {
  printf "\n%-52s %9s %9s\n", "bench_ros (" size ", T=" t ", W=" w ")", "Hz", "ms/frame"
  printf "%-52s %9.3f %9.1f\n", "core alone (bench_core, median)", 1000 / core_ms, core_ms
  printf "%-52s %9.3f %9.1f\n", "node saturated: output rate | core time in node", rate, sat_inf
  printf "%-52s %9s %9.1f\n", "node paced: arrival->publish latency (median)", "-", lat
  printf "%-52s %9s %9.1f\n", "node paced: core time in node (median)", "-", paced_inf
  printf "ROS overhead vs the core time in the node: rate %.1f%%, latency %.1f%% (target <= 10%%)\n",
    100 * (1 - rate * sat_inf / 1000), 100 * (lat / paced_inf - 1)
  printf "node vs bench_core (drifts with the shared machine load): rate %.1f%%, latency %.1f%%\n",
    100 * (1 - rate * core_ms / 1000), 100 * (lat / core_ms - 1)
}'
