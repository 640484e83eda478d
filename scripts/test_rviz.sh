#!/usr/bin/env bash
# rviz screenshot test (run by scripts/test.sh): Debian's rviz with the shipped
# rviz/bayes_stereo.rviz under Xvfb with software GL, while raw EuRoC frames (make_bag --euroc)
# play through bayes_stereo_raw.launch rviz:=true with the defaults. Takes a screenshot into
# build/rviz/rviz_screenshot.png (kept for people to look at) and checks that each of the four
# quadrants of the overview panel (left | disparity / aleatoric sigma | epistemic sigma) shows
# non-uniform content, that the three colour maps are in colour (rviz's grey "No Image" placeholder
# and a black panel both fail), and that the 3D view shows coloured points.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
MODEL=""
# shellcheck source=scripts/ros_common.sh
source "$ROOT/scripts/ros_common.sh"
# scripts/test.sh has built the workspace: only source it.
WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
set +u  # the catkin / ROS env hooks read unset variables
# shellcheck disable=SC1091
source "$WS/devel/setup.bash"
set -u
BIN="$WS/devel/lib/bayes_stereo"
ros_scratch bayes_stereo_rviz
OUT="$ROOT/build/rviz"
mkdir -p "$OUT"
SHOT="$OUT/rviz_screenshot.png"
rm -f "$SHOT"
DATA="${BAYES_STEREO_DATA:-}"
if [ -z "$DATA" ]; then
  if [ -d "$ROOT/../shared/data" ]; then DATA="$ROOT/../shared/data"; else DATA=/work/shared/data; fi
fi
[ -d "$DATA/euroc_micro" ] || { echo "test_rviz: $DATA/euroc_micro is absent (set BAYES_STEREO_DATA)" >&2; exit 1; }
BAG="$OUT/euroc_micro_20.bag"
"$BIN/make_bag" --euroc "$DATA/euroc_micro" --frames 20 --out "$BAG" >/dev/null

# The rviz window (1600x900, Window Geometry in the .rviz file) fills the screen.
Xvfb -displayfd 3 -screen 0 1600x900x24 -nolisten tcp 3>"$TMP/display" >"$TMP/xvfb.log" 2>&1 &
PIDS+=($!)
for _ in $(seq 50); do [ -s "$TMP/display" ] && break; sleep 0.1; done
[ -s "$TMP/display" ] || { echo "test_rviz: Xvfb did not start" >&2; cat "$TMP/xvfb.log" >&2; exit 1; }
export DISPLAY=":$(head -1 "$TMP/display")" LIBGL_ALWAYS_SOFTWARE=1
ros_start_roscore
roslaunch bayes_stereo bayes_stereo_raw.launch camera:=/stereo rviz:=true >"$TMP/launch.log" 2>&1 &
PIDS+=($!)
# The node subscribes lazily: rviz's subscriptions start the pipeline. 20 Hz recording at 2 Hz.
rosbag play -q --loop -r 0.1 "$BAG" __name:=rviz_test_player >"$TMP/play.log" 2>&1 &
PIDS+=($!)
# Three overviews published (rviz is subscribed and the ranges have settled), then a few rendered
# frames of rviz (15 fps).
if ! timeout 150 rostopic echo -n 3 /stereo/viz/overview/header/seq >"$TMP/overview.log" 2>&1; then
  echo "test_rviz: no viz/overview within 150 s" >&2
  tail -30 "$TMP/launch.log" >&2
  exit 1
fi
size="$(timeout 30 rostopic echo -n 1 /stereo/viz/overview/width)"
width="$(echo "$size" | head -1)"
height="$(timeout 30 rostopic echo -n 1 /stereo/viz/overview/height | head -1)"
# rostopic's own subscription starts the pipeline too, so the overviews can come before rviz
# (software GL) has mapped its windows: on a loaded machine it had not, 4 s later.
# Wait for its render windows (below), up to 90 s, then a few rendered frames.
for _ in $(seq 1 90); do
  [ "$(xwininfo -root -tree | grep -c 'has no name): ()')" -ge 2 ] && break
  sleep 1
done
sleep 4
import -window root "$SHOT"
echo "test_rviz: screenshot $SHOT (overview ${width}x${height})"
grep -E "input [0-9]+x[0-9]+ -> network|measured" "$TMP/launch.log" | sed 's/^/  /' || true

# The overview panel's picture area: the Overview dock's render window (xwininfo: the native
# child windows of rviz; the largest one left of x = 800 is the image panel, the largest right of
# it the 3D view).
read -r px py pw ph < <(xwininfo -root -tree | awk '/has no name\): \(\)/ {
    split($(NF-1), g, "[x+]"); split($NF, a, "+"); w = g[1]; h = g[2]; x = a[2]; y = a[3];
    if (x < 800 && w * h > best) { best = w * h; r = x " " y " " w " " h } }
  END { print r }')
read -r vx vy vw vh < <(xwininfo -root -tree | awk '/has no name\): \(\)/ {
    split($(NF-1), g, "[x+]"); split($NF, a, "+"); w = g[1]; h = g[2]; x = a[2]; y = a[3];
    if (x >= 800 && w * h > best) { best = w * h; r = x " " y " " w " " h } }
  END { print r }')
[ -n "${pw:-}" ] && [ -n "${vw:-}" ] || { echo "test_rviz: rviz's render windows not found" >&2; xwininfo -root -tree >&2; exit 1; }
echo "test_rviz: image panel ${pw}x${ph}+${px}+${py}, 3D view ${vw}x${vh}+${vx}+${vy}"
# rviz fits the picture into the panel keeping its aspect, centred.
python3 - "$SHOT" "$px" "$py" "$pw" "$ph" "$width" "$height" "$vx" "$vy" "$vw" "$vh" <<'PY'
import subprocess, sys
shot = sys.argv[1]
px, py, pw, ph, iw, ih, vx, vy, vw, vh = (int(v) for v in sys.argv[2:])
s = min(pw / iw, ph / ih)
dw, dh = iw * s, ih * s
x0, y0 = px + (pw - dw) / 2, py + (ph - dh) / 2
def stats(x, y, w, h):
    # mean saturation (HSL) and grey standard deviation, both in [0, 1]
    out = subprocess.check_output(["convert", shot, "-crop", "%dx%d+%d+%d" % (w, h, x, y), "+repage",
        "(", "+clone", "-colorspace", "HSL", "-channel", "G", "-separate", ")",
        "-delete", "0", "-format", "%[fx:mean]", "info:"]).decode().split()
    sd = subprocess.check_output(["convert", shot, "-crop", "%dx%d+%d+%d" % (w, h, x, y), "+repage",
        "-colorspace", "Gray", "-format", "%[fx:standard_deviation]", "info:"]).decode().split()
    return float(out[0]), float(sd[0])
names = ["left image", "disparity", "aleatoric sigma", "epistemic sigma"]
failed = []
for i, name in enumerate(names):
    qx, qy = x0 + (i % 2) * dw / 2, y0 + (i // 2) * dh / 2
    # the inner 60% of the quadrant (clear of the caption band and the borders)
    sat, sd = stats(int(qx + 0.2 * dw / 2), int(qy + 0.2 * dh / 2), int(0.6 * dw / 2), int(0.6 * dh / 2))
    # A uniform panel (a broken pipeline) has std ~0. An informative sigma map can be flat in its
    # centre: the default's aleatoric sigma there, with left-padded hints everywhere, is 0.029.
    ok = sd > 0.01 and (i == 0 or sat > 0.25)
    print("  %-16s grey std %.3f, mean saturation %.3f: %s" % (name, sd, sat, "ok" if ok else "FAIL"))
    if not ok:
        failed.append(name)
sat, sd = stats(vx, vy, vw, vh)
ok = sat > 0.02
print("  %-16s grey std %.3f, mean saturation %.3f: %s" % ("3D view", sd, sat, "ok" if ok else "FAIL"))
if not ok:
    failed.append("3D view (no coloured points)")
if failed:
    print("test_rviz: FAIL: uniform or grey panels: " + ", ".join(failed))
    sys.exit(1)
print("test_rviz: PASS")
PY
