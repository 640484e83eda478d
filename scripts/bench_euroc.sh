#!/usr/bin/env bash
# Real-rig benchmark (not a test): the raw EuRoC MAV excerpt (95 frames of 752x480
# mono8, 20 Hz) made into a bag (make_bag --euroc) and played at RATE Hz through
# bayes_stereo_raw.launch camera:=/stereo with the defaults (plus any NAME:=VALUE arguments).
# A subscriber on depth starts the lazy pipeline. Prints the node's counters and latencies and the
# publish ratio = processed / frames played.
#   scripts/bench_euroc.sh [--rate 2] [--frames 95] [NAME:=VALUE ...]
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
RATE=2 FRAMES=95 ARGS=()
while [ $# -gt 0 ]; do
  case "$1" in
    --rate) RATE="$2"; shift 2 ;;
    --frames) FRAMES="$2"; shift 2 ;;
    *:=*) ARGS+=("$1"); shift ;;
    *) echo "usage: $0 [--rate HZ] [--frames N] [NAME:=VALUE ...]" >&2; exit 2 ;;
  esac
done
MODEL=""
# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
ros_source_workspace  # build first (scripts/build.sh)
ros_scratch bayes_stereo_euroc
DATA="${BAYES_STEREO_DATA:-}"
if [ -z "$DATA" ]; then
  if [ -d "$ROOT/../shared/data" ]; then DATA="$ROOT/../shared/data"; else DATA=/work/shared/data; fi
fi
BAG="$TMP/euroc.bag"
"$BIN/make_bag" --euroc "$DATA/euroc_micro" --frames "$FRAMES" --out "$BAG"
ros_start_roscore
roslaunch bayes_stereo bayes_stereo_raw.launch camera:=/stereo "${ARGS[@]}" >"$TMP/node.log" 2>&1 &
LAUNCH_PID=$!
PIDS+=($LAUNCH_PID)
rostopic echo /stereo/depth/image_rect/header/seq >"$TMP/depth.log" 2>&1 &
PIDS+=($!)
# The node is up (model loaded) when its dynamic_reconfigure service exists.
up() { rosservice list 2>/dev/null | grep -q '^/stereo/bayes_stereo/set_parameters$'; }
for _ in $(seq 240); do up && break; sleep 0.5; done
up || { echo "bench_euroc: the node did not start" >&2; tail -20 "$TMP/node.log" >&2; exit 1; }
SCALE="$(python3 -c "print($RATE / 20.0)")"
t0=$SECONDS
rosbag play -q --wait-for-subscribers -r "$SCALE" "$BAG" __name:=euroc_bench_player
echo "played $FRAMES frames at $RATE Hz in $((SECONDS - t0)) s"
sleep 5  # the last frames finish
kill -INT "$LAUNCH_PID"
wait "$LAUNCH_PID" 2>/dev/null || true
grep -E "input [0-9]+x[0-9]+ -> network|measured" "$TMP/node.log" | sed "s/\x1b\[[0-9;]*m//g; s/^/  /"
line="$(grep -o "received [0-9]*, processed .*" "$TMP/node.log" | tail -1 | sed "s/\x1b\[[0-9;]*m//g")"
echo "node: $line"
grep -o "online adaptation: .*" "$TMP/node.log" | tail -1 | sed "s/\x1b\[[0-9;]*m//g" || true
processed="$(echo "$line" | sed -n 's/.*processed \([0-9]*\).*/\1/p')"
python3 -c "print('publish ratio: %d / %d = %.1f%%' % ($processed, $FRAMES, 100.0 * $processed / $FRAMES))"
