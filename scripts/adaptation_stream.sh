#!/usr/bin/env bash
# Online-adaptation measurement (not a test; docs/online_adaptation.md, "How it is measured"):
# plays one stream through the node with online_adaptation on, looped, at 10 Hz, for a stated
# wall-clock time or number of frames, saving the adapted model every SNAP seconds, and logs the
# node's RSS and the adaptation's diagnostics over time.
#   scripts/adaptation_stream.sh --stream NAME --out DIR [--seconds 600 | --frames N]
#                                [--snapshot-every 300] [--diagnostics-every 30] [--off]
#                                [NAME:=VALUE ...]
# Streams (images only: no ground truth is read):
#   middlebury  the stream half of the fixed Middlebury 2005/2006 split (13 scenes)
#   swapped     the stream half with left and right exchanged
#   black       the stream half with a black right camera
#   frozen      the left views of Art, Books and Dolls (one size), Art's right view throughout
#   euroc       the raw EuRoC excerpt (make_bag --euroc) through bayes_stereo_raw.launch
# --off: the same run with online_adaptation false (the cost comparison).
# Writes DIR/node.log, DIR/adapted_NAME.pt, DIR/snapshots/NAME_SSSSSs.pt, DIR/rss.tsv (s, kB),
# DIR/adaptation.tsv (s, the save service's answer: version, steps, swaps, rollbacks),
# DIR/diagnostics.tsv (every DIAG s, default 30: the adaptation's /diagnostics values: steps,
# the last step's loss, swaps, rollbacks, the last guard's photometric error and SGBM error of
# the weights in use and the candidate) and DIR/summary.txt.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
STREAM="" OUT="" SECONDS_PLAY=600 FRAMES=0 SNAP=300 ADAPT=true ARGS=() DIAG=30
while [ $# -gt 0 ]; do
  case "$1" in
    --stream) STREAM="$2"; shift 2 ;;
    --out) OUT="$2"; shift 2 ;;
    --seconds) SECONDS_PLAY="$2"; shift 2 ;;
    --frames) FRAMES="$2"; shift 2 ;;
    --snapshot-every) SNAP="$2"; shift 2 ;;
    --diagnostics-every) DIAG="$2"; shift 2 ;;
    --off) ADAPT=false; shift ;;
    *:=*) ARGS+=("$1"); shift ;;
    *) echo "usage: $0 --stream middlebury|swapped|black|frozen|euroc --out DIR [--seconds S | --frames N] [--snapshot-every S] [--diagnostics-every S] [--off] [NAME:=VALUE ...]" >&2; exit 2 ;;
  esac
done
[ -n "$STREAM" ] && [ -n "$OUT" ] || { echo "$0: --stream and --out are required" >&2; exit 2; }
DATA="${BAYES_STEREO_DATA:-}"
if [ -z "$DATA" ]; then
  if [ -d "$ROOT/../shared/data" ]; then DATA="$ROOT/../shared/data"; else DATA=/work/shared/data; fi
fi
MB="$DATA/middlebury_v2"
# The fixed split (docs/online_adaptation.md); the evaluation half is never played.
STREAM_HALF=(Art Books Dolls Baby1 Baby2 Baby3 Cloth1 Cloth2 Cloth3 Cloth4 Flowerpots Lampshade1 Lampshade2)
MODEL=""
# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
ros_source_workspace  # build first (scripts/build.sh)
ros_default_model adaptation_stream
ros_scratch bayes_stereo_adaptation
mkdir -p "$OUT/snapshots"
OUT="$(cd "$OUT" && pwd)"
ADAPTED="$OUT/adapted_$STREAM.pt"
rm -f "$ADAPTED" "$OUT"/snapshots/*.pt  # a fresh run (the node resumes from an existing file)

# A black PNG of the size of PNG $1, written to $2 (grey, 8 bit).
black_like() {
  python3 - "$1" "$2" <<'EOF'
import struct, sys, zlib
w, h = struct.unpack(">II", open(sys.argv[1], "rb").read()[16:24])
def chunk(t, d): return struct.pack(">I", len(d)) + t + d + struct.pack(">I", zlib.crc32(t + d) & 0xffffffff)
raw = b"".join(b"\0" + bytes(w) for _ in range(h))
png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
open(sys.argv[2], "wb").write(png + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b""))
EOF
}

BAG="$TMP/stream.bag" LAUNCH=bayes_stereo.launch PAIRS=()
case "$STREAM" in
  euroc) "$BIN/make_bag" --euroc "$DATA/euroc_micro" --out "$BAG" --rate 20 >/dev/null
         LAUNCH=bayes_stereo_raw.launch RATE_SCALE=0.5 ;;  # recorded at 20 Hz, played at 10
  middlebury|swapped|black|frozen)
    SCENES=("${STREAM_HALF[@]}")
    # frozen: the stream half's scenes of Art's size (one rig, one size), Art's right view throughout
    [ "$STREAM" = frozen ] && SCENES=(Art Books Dolls)
    for s in "${SCENES[@]}"; do
      l="$MB/$s/view1.png" r="$MB/$s/view5.png"
      case "$STREAM" in
        swapped) PAIRS+=(--pair "$r" "$l") ;;
        black) black_like "$r" "$TMP/black_$s.png"; PAIRS+=(--pair "$l" "$TMP/black_$s.png") ;;
        frozen) PAIRS+=(--pair "$l" "$MB/Art/view5.png") ;;
        *) PAIRS+=(--pair "$l" "$r") ;;
      esac
    done
    "$BIN/make_bag" --out "$BAG" --rate 10 "${PAIRS[@]}" >/dev/null
    RATE_SCALE=1 ;;
  *) echo "$0: unknown stream '$STREAM'" >&2; exit 2 ;;
esac

# One /diagnostics message's adaptation values (rostopic echo's key/value lines) as one row:
# steps, loss, swaps, rollbacks, then the guard's "photometric A -> B, SGBM C -> D px" figures.
diag_row() {
  awk -F'"' '/key: "adaptation (steps|loss|swaps|rollbacks|guard)/ {k = $2; getline; v[k] = $2}
    END {
      g = v["adaptation guard (in use -> candidate)"]
      n = split(g, f, /[ ,]+/)
      printf "%s\t%s\t%s\t%s\t%s\t%s\t%s\t%s\n", v["adaptation steps"], v["adaptation loss"],
        v["adaptation swaps"], v["adaptation rollbacks"], f[2], f[4], f[6], f[8]
    }'
}

# "S ANSWER" (the save service's answer, over several lines) -> "S<TAB>weights version ..."
saved_line() {
  tr '\n' ' ' | sed -E 's/\\ +/ /g; s/ +/ /g; s/^([0-9]+) .*(weights version[^)]*).*/\1\t\2/'
  echo
}

ros_start_roscore
roslaunch bayes_stereo "$LAUNCH" camera:=/stereo online_adaptation:="$ADAPT" \
  adapted_model_path:="$ADAPTED" "${ARGS[@]}" >"$OUT/node.log" 2>&1 &
LAUNCH_PID=$!
PIDS+=($LAUNCH_PID)
rostopic echo /stereo/depth/image_rect/header/seq >/dev/null 2>&1 &
PIDS+=($!)
up() { rosservice list 2>/dev/null | grep -q '^/stereo/bayes_stereo/set_parameters$'; }
for _ in $(seq 240); do up && break; sleep 0.5; done
up || { echo "adaptation_stream: the node did not start" >&2; tail -20 "$OUT/node.log" >&2; exit 1; }
# The node's process: the standalone node, or the raw launch file's nodelet manager.
NODE_PID="$(pgrep -n -f 'bayes_stereo_node' || pgrep -n -f '__name:=bayes_stereo_manager' || true)"

# The length of the run: --frames at 10 Hz, else --seconds.
if [ "$FRAMES" -gt 0 ]; then SECONDS_PLAY=$(( (FRAMES + 9) / 10 )); fi
rosbag play -q -l --wait-for-subscribers -r "$RATE_SCALE" "$BAG" __name:=adaptation_player >/dev/null 2>&1 &
PLAY_PID=$!
PIDS+=($PLAY_PID)
printf "s\tkB\n" >"$OUT/rss.tsv"
printf "s\tsaved\n" >"$OUT/adaptation.tsv"
printf "s\tsteps\tloss\tswaps\trollbacks\tguard_photometric_in_use\tguard_photometric_candidate\tguard_sgbm_px_in_use\tguard_sgbm_px_candidate\n" \
  >"$OUT/diagnostics.tsv"
t0=$SECONDS next_snap=$SNAP next_diag=$DIAG
while [ $((SECONDS - t0)) -lt "$SECONDS_PLAY" ]; do
  sleep 5
  el=$((SECONDS - t0))
  if [ -n "$NODE_PID" ] && [ -r "/proc/$NODE_PID/status" ]; then
    printf "%d\t%s\n" "$el" "$(awk '/^VmRSS/ {print $2}' "/proc/$NODE_PID/status")" >>"$OUT/rss.tsv"
  fi
  if [ "$ADAPT" = true ] && [ "$el" -ge "$next_snap" ]; then
    if msg="$(rosservice call /stereo/bayes_stereo/save_adapted_model 2>&1)"; then
      cp "$ADAPTED" "$OUT/snapshots/${STREAM}_$(printf %05d "$el")s.pt"
      echo "$el $msg" | saved_line >>"$OUT/adaptation.tsv"
    fi
    next_snap=$((next_snap + SNAP))
  fi
  if [ "$ADAPT" = true ] && [ "$el" -ge "$next_diag" ]; then
    if d="$(timeout 10 rostopic echo -n 1 /diagnostics 2>/dev/null | diag_row)"; then
      printf "%d\t%s\n" "$el" "$d" >>"$OUT/diagnostics.tsv"
    fi
    next_diag=$((next_diag + DIAG))
  fi
done
kill -INT "$PLAY_PID" 2>/dev/null || true
sleep 3  # the last frames finish
if [ "$ADAPT" = true ]; then
  msg="$(rosservice call /stereo/bayes_stereo/save_adapted_model 2>&1 || true)"
  echo "$((SECONDS - t0)) $msg" | saved_line >>"$OUT/adaptation.tsv"
fi
kill -INT "$LAUNCH_PID"
wait "$LAUNCH_PID" 2>/dev/null || true

{
  echo "stream $STREAM, online_adaptation $ADAPT, $SECONDS_PLAY s at 10 Hz, model $MODEL"
  grep -o "received [0-9]*, processed .*" "$OUT/node.log" | tail -1 | sed "s/\x1b\[[0-9;]*m//g"
  grep -o "online adaptation: .*" "$OUT/node.log" | tail -1 | sed "s/\x1b\[[0-9;]*m//g" || true
  awk 'NR == 2 {a = $2} END {if (a) printf "RSS: %d kB at %d s -> %d kB at %d s (%+.1f%%)\n", a, f, $2, $1, 100 * ($2 - a) / a} NR == 2 {f = $1}' "$OUT/rss.tsv"
} | tee "$OUT/summary.txt"
