#!/usr/bin/env bash
# The online-adaptation measurement of docs/online_adaptation.md (not a test; ~1 h on 2 cores):
# each stage plays its streams through the node (scripts/adaptation_stream.sh) and evaluates the
# saved weights against the starting model in one `evaluate` run, T = 8, at the node's budget.
#   scripts/adaptation_study.sh OUT [--stages middlebury,hostile,euroc,cost,evaluate]
#                               [--middlebury-seconds 1800] [--euroc-seconds 900]
# Stages (each writes OUT/<stream>/ as adaptation_stream.sh does):
#   middlebury  the stream half, looped, for --middlebury-seconds (snapshots every 300 s)
#   hostile     swapped, black and frozen streams, 200 frames each
#   euroc       the raw EuRoC excerpt, looped, for --euroc-seconds
#   cost        the EuRoC bag for 1000 frames with adaptation off, then on (frame rate, RSS)
#   evaluate    OUT/eval_*: the evaluation half (starting model, each snapshot, each hostile
#               stream's weights), the stream half (its own rows: adapted online on these
#               images), and the EuRoC weights on all of Middlebury 2001-2006 and KITTI 2012
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
OUT="${1:?usage: $0 OUT [--stages LIST] [--middlebury-seconds S] [--euroc-seconds S]}"
shift
STAGES="middlebury,hostile,euroc,cost,evaluate" MB_SECONDS=1800 EUROC_SECONDS=900
while [ $# -gt 0 ]; do
  case "$1" in
    --stages) STAGES="$2"; shift 2 ;;
    --middlebury-seconds) MB_SECONDS="$2"; shift 2 ;;
    --euroc-seconds) EUROC_SECONDS="$2"; shift 2 ;;
    *) echo "$0: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
has() { [[ ",$STAGES," == *",$1,"* ]]; }
DATA="${BAYES_STEREO_DATA:-}"
if [ -z "$DATA" ]; then
  if [ -d "$ROOT/../shared/data" ]; then DATA="$ROOT/../shared/data"; else DATA=/work/shared/data; fi
fi
MODEL="$ROOT/models/fast_probabilistic_guided_window3.pt"
BIN="${BAYES_STEREO_WS:-$ROOT/build/.ws}/devel/lib/bayes_stereo"
STREAM="$ROOT/scripts/adaptation_stream.sh"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

has middlebury && "$STREAM" --stream middlebury --out "$OUT/middlebury" --seconds "$MB_SECONDS" \
  --snapshot-every 300
if has hostile; then
  for s in swapped black frozen; do
    "$STREAM" --stream "$s" --out "$OUT/$s" --frames 200 --snapshot-every 100000
  done
fi
has euroc && "$STREAM" --stream euroc --out "$OUT/euroc" --seconds "$EUROC_SECONDS" \
  --snapshot-every 300
if has cost; then
  "$STREAM" --stream euroc --out "$OUT/cost_off" --frames 1000 --off
  "$STREAM" --stream euroc --out "$OUT/cost_on" --frames 1000 --snapshot-every 100000
fi
has evaluate || exit 0

# The fixed split as folders of links (the shared data stays where it is).
split_dir() {
  local dir="$1"
  shift
  mkdir -p "$dir"
  for s in "$@"; do ln -sfn "$DATA/middlebury_v2/$s" "$dir/$s"; done
}
split_dir "$OUT/split/evaluation" Laundry Moebius Reindeer Aloe Bowling1 Bowling2 Midd1 Midd2 \
  Monopoly Rocks1 Rocks2 Wood1 Wood2
split_dir "$OUT/split/stream" Art Books Dolls Baby1 Baby2 Baby3 Cloth1 Cloth2 Cloth3 Cloth4 \
  Flowerpots Lampshade1 Lampshade2
# What the node publishes: its default budget (config/default.yaml; the recorded study of
# docs/online_adaptation.md ran at the earlier default, 76800).
EVAL=(--samples 8 --workers 2 --threads-per-worker 1 --panels 0 --max-input-pixels 130000
  --upsampling joint_bilateral)
models() {  # the starting model, then every existing file given
  local m=(--model "$MODEL") f
  for f in "$@"; do [ -f "$f" ] && m+=(--model "$f"); done
  echo "${m[@]}"
}
# shellcheck disable=SC2046
{
  "$BIN/evaluate" --dataset middlebury2001 --root "$OUT/split/evaluation" "${EVAL[@]}" \
    $(models "$OUT"/middlebury/snapshots/*.pt "$OUT/middlebury/adapted_middlebury.pt" \
      "$OUT/swapped/adapted_swapped.pt" "$OUT/black/adapted_black.pt" "$OUT/frozen/adapted_frozen.pt") \
    --out "$OUT/eval_evaluation_half"
  "$BIN/evaluate" --dataset middlebury2001 --root "$OUT/split/stream" "${EVAL[@]}" \
    $(models "$OUT"/middlebury/snapshots/*.pt "$OUT/middlebury/adapted_middlebury.pt") \
    --out "$OUT/eval_stream_half"
  "$BIN/evaluate" --dataset middlebury2001 --root "$DATA/middlebury_v2" "${EVAL[@]}" \
    $(models "$OUT/euroc/adapted_euroc.pt") --out "$OUT/eval_euroc_middlebury"
  "$BIN/evaluate" --dataset kitti2012 --root "$DATA/kitti2012" "${EVAL[@]}" \
    $(models "$OUT/euroc/adapted_euroc.pt") --out "$OUT/eval_euroc_kitti"
} >"$OUT/evaluate.log" 2>&1
for d in eval_evaluation_half eval_stream_half eval_euroc_middlebury eval_euroc_kitti; do
  echo "== $d"
  cat "$OUT/$d/table.md" 2>/dev/null || echo "(missing: $OUT/evaluate.log)"
done
