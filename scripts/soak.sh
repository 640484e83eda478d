#!/usr/bin/env bash
# Soak test (a benchmark, not a CI test): FRAMES synthetic 320x240 frames stamped at
# 10 Hz, played at SPEEDx (default 1000 frames at 10x = 100 Hz) through bayes_stereo_node with
# config/default.yaml and the shipped model. Samples the node's resident memory from /proc every
# 0.2 s; the frame index of a sample is the player's rate x the time since the first frame.
# Prints RSS at frame 100 and at the last frame, their ratio, and the node's counters
# (received = processed + dropped). The node runs on the bag's clock (--clock, /use_sim_time), so
# its stamp->publish latency is in bag time: the wall-clock latency times --speed.
# Also the rate check: --speed 1 --mode propagation plays the bag at its own 10 Hz.
#   scripts/soak.sh [--frames 1000] [--speed 10] [--mode mc|propagation] [--bf16]
#                   [--in-flight N] [--workers W]
# --bf16: the node's bf16_3d parameter (3D convolutions in bfloat16). --in-flight: the node's
# frames_in_flight (default 1); --workers: its num_workers (default 2).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
FRAMES=1000 SPEED=10 MODE=mc BF16=false IN_FLIGHT=1 WORKERS=2
while [ $# -gt 0 ]; do
  case "$1" in
    --frames) FRAMES="$2"; shift 2 ;;
    --speed) SPEED="$2"; shift 2 ;;
    --mode) MODE="$2"; shift 2 ;;
    --bf16) BF16=true; shift ;;
    --in-flight) IN_FLIGHT="$2"; shift 2 ;;
    --workers) WORKERS="$2"; shift 2 ;;
    *) echo "usage: $0 [--frames N] [--speed X] [--mode mc|propagation] [--bf16] [--in-flight N] [--workers W]" >&2; exit 2 ;;
  esac
done
[ "$FRAMES" -ge 100 ] || { echo "soak: --frames must be >= 100" >&2; exit 2; }
MODEL="" SAMPLES=8
# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
ros_source_workspace  # build first (scripts/build.sh)
ros_scratch bayes_stereo_soak
ros_default_model soak
"$BIN/make_bag" --synthetic "$FRAMES" --rate 10 --size 320x240 --out "$TMP/soak.bag" >/dev/null
ros_start_roscore
# Bag time: the node's stamp->publish latency compares header stamps with ros::Time::now(), so
# the bag is played with --clock and the node runs on that clock (as a ROS user plays a bag).
rosparam set /use_sim_time true
NODE_PARAMS="uncertainty_mode=$MODE bf16_3d=$BF16 frames_in_flight=$IN_FLIGHT" ros_start_node
up() { rosservice list 2>/dev/null | grep -q '^/stereo/bayes_stereo/set_parameters$'; }
for _ in $(seq 240); do up && break; sleep 0.5; done
up || { echo "soak: the node did not start" >&2; tail -20 "$TMP/node.log" >&2; exit 1; }
# A subscriber starts the lazy pipeline.
rostopic echo /stereo/disparity/header/seq >/dev/null 2>&1 &
PIDS+=($!)
sleep 2
rss() { awk '/^VmRSS:/ {print $2}' "/proc/$NODE_PID/status"; }
(
  t0="$(date +%s%N)"
  while kill -0 "$NODE_PID" 2>/dev/null; do
    echo "$((($(date +%s%N) - t0) / 1000000)) $(rss)"  # ms since the first frame, KiB
    sleep 0.2
  done
) >"$TMP/rss.log" 2>/dev/null &
MON=$!
PIDS+=($MON)
t_play=$SECONDS
rosbag play -q --clock -r "$SPEED" "$TMP/soak.bag" __name:=soak_player
echo "played $FRAMES frames at $(python3 -c "print(10 * $SPEED)") Hz in $((SECONDS - t_play)) s ($MODE, bf16_3d $BF16, frames_in_flight $IN_FLIGHT, num_workers $WORKERS)"
sleep 5  # the frames in flight finish
kill "$MON" 2>/dev/null || true
kill -INT "$NODE_PID"
wait "$NODE_PID" 2>/dev/null || true
line="$(ros_node_counters | sed "s/\x1b\[[0-9;]*m//g")"
echo "node: $line"
python3 - "$TMP/rss.log" "$FRAMES" "$SPEED" "$line" <<'EOF'
import re, sys
log, frames, speed, line = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
rows = [tuple(map(float, l.split())) for l in open(log) if len(l.split()) == 2]
if not rows:
    sys.exit("soak: no RSS sample")
rate = 10.0 * speed  # frames per second of the player
def at(frame):
    t = 1000.0 * frame / rate  # ms
    return min(rows, key=lambda r: abs(r[0] - t))[1] / 1024.0
r100, rend = at(100), at(frames)
print("RSS frame 100: %.1f MiB, frame %d: %.1f MiB, ratio %.3f (target <= 1.05)" %
      (r100, frames, rend, rend / r100))
print("RSS by frame: " + ", ".join("%d: %.0f" % (f, at(f)) for f in
                                   range(frames // 10, frames + 1, frames // 10)) + " MiB")
m = re.search(r"received (\d+), processed (\d+)", line)
if m:
    print("received %s, processed %s (the counters line above lists the drops)" % m.groups())
    seconds = frames / rate
    print("published %.1f Hz (processed / %.1f s of the bag at %g Hz)" %
          (int(m.group(2)) / seconds, seconds, rate))
EOF
