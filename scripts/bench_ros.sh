#!/usr/bin/env bash
# ROS overhead benchmark (not a test): the core estimator alone (bench_core) next to
# bayes_stereo_node fed from a bag, same input size, model, T and workers, in the same run.
#   saturated: the bag runs at 2x the core's rate (max_pending 1 drops the surplus): output rate
#   paced:     the bag runs at 0.5x the core's rate: stamp-to-publish latency
# ROS overhead = 1 - node rate / core rate, and node latency / core time - 1 (target <= 10%).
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
WS="${BAYES_STEREO_WS:-$ROOT/build/ws}"
export BAYES_STEREO_WS="$WS"
./scripts/build.sh
# shellcheck disable=SC1091
source "$WS/devel/setup.bash"
BIN="$WS/devel/lib/bayes_stereo"
if [ -z "$MODEL" ]; then
  if [ -f "$ROOT/models/fast_probabilistic.pt" ]; then MODEL="$ROOT/models/fast_probabilistic.pt"
  else MODEL="random:probabilistic:fast"; echo "bench_ros: default model not shipped yet: timing $MODEL (same architecture, untrained)"; fi
fi

TMP="$(mktemp -d /tmp/bayes_stereo_bench.XXXXXX)"
PIDS=()
cleanup() {
  for ((i = ${#PIDS[@]} - 1; i >= 0; i--)); do kill -INT "${PIDS[$i]}" 2>/dev/null || true; done
  for pid in "${PIDS[@]}"; do wait "$pid" 2>/dev/null || true; done
  rm -rf "$TMP"
}
trap cleanup EXIT

CORE_LINE="$("$BIN/bench_core" --model "$MODEL" --size "$SIZE" --samples "$SAMPLES" --workers "$WORKERS" --frames 10)"
echo "$CORE_LINE"
CORE_MS="$(sed -n 's/.*median \([0-9.]*\).*/\1/p' <<<"$CORE_LINE")"
CORE_HZ="$(awk -v ms="$CORE_MS" 'BEGIN { printf "%.4f", 1000 / ms }')"

PORT="$(python3 -c 'import socket; s = socket.socket(); s.bind(("", 0)); print(s.getsockname()[1])')"
export ROS_MASTER_URI="http://localhost:$PORT" ROS_LOG_DIR="$TMP/log"
roscore -p "$PORT" >"$TMP/roscore.log" 2>&1 &
PIDS+=($!)
for _ in $(seq 100); do rosparam list >/dev/null 2>&1 && break; sleep 0.2; done
rosparam set /use_sim_time true
rosparam load "$ROOT/config/default.yaml" /stereo/bayes_stereo
rosparam set /stereo/bayes_stereo/model "$MODEL"
rosparam set /stereo/bayes_stereo/num_samples "$SAMPLES"
rosparam set /stereo/bayes_stereo/num_workers "$WORKERS"
"$BIN/bayes_stereo_node" __ns:=/stereo __name:=bayes_stereo >"$TMP/node.log" 2>&1 &
NODE_PID=$!
PIDS+=($NODE_PID)

run() {  # name, bag rate (Hz)
  local name="$1" rate="$2"
  "$BIN/make_bag" --out "$TMP/$name.bag" --rate "$rate" --size "$SIZE" --synthetic "$FRAMES" >/dev/null
  rosbag record -O "$TMP/$name.rec.bag" /stereo/disparity_uncertainty __name:=rec_$name >"$TMP/$name.rec.log" 2>&1 &
  local rec=$!
  rosbag play --clock --hz=1000 --wait-for-subscribers -q "$TMP/$name.bag"
  sleep "$(awk -v ms="$CORE_MS" 'BEGIN { printf "%.1f", 2 * ms / 1000 + 1 }')"
  kill -INT "$rec"; wait "$rec" || true
  "$BIN/demo_report" --input "$TMP/$name.bag" --recorded "$TMP/$name.rec.bag" --out "$TMP" --panels 0 \
    >"$TMP/$name.txt"
  grep -E "outputs recorded|output rate|latency|core inference" "$TMP/$name.txt" | sed "s/^/  $name: /"
}
echo "saturated run: bag at 2x the core rate, $FRAMES frames"
run saturated "$(awk -v hz="$CORE_HZ" 'BEGIN { printf "%.4f", 2 * hz }')"
echo "paced run: bag at 0.5x the core rate, $FRAMES frames"
run paced "$(awk -v hz="$CORE_HZ" 'BEGIN { printf "%.4f", 0.5 * hz }')"
kill -INT "$NODE_PID"; wait "$NODE_PID" || true
grep -o 'received [0-9]*, processed .*' "$TMP/node.log" | tail -1 | sed 's/^/node counters: /'

RATE="$(sed -n 's/.*output rate: \([0-9.]*\).*/\1/p' "$TMP/saturated.txt")"
LAT="$(sed -n 's/.*median \([0-9.]*\) ms.*/\1/p' "$TMP/paced.txt" | head -1)"
awk -v core_ms="$CORE_MS" -v rate="$RATE" -v lat="$LAT" -v size="$SIZE" -v t="$SAMPLES" -v w="$WORKERS" 'BEGIN {
  core_hz = 1000 / core_ms
  printf "\n%-44s %10s %10s\n", "bench_ros (" size ", T=" t ", W=" w ")", "rate Hz", "ms/frame"
  printf "%-44s %10.3f %10.1f\n", "core estimator (bench_core median)", core_hz, core_ms
  printf "%-44s %10.3f %10s\n", "node, saturated (output rate)", rate, "-"
  printf "%-44s %10s %10.1f\n", "node, paced (stamp-to-publish latency median)", "-", lat
  printf "ROS overhead: rate %.1f%%, latency %.1f%% (target <= 10%%)\n", 100 * (1 - rate / core_hz), 100 * (lat / core_ms - 1)
}'
