#!/usr/bin/env bash
# Starts N local ranks of `train` (or of `adapt`) on 127.0.0.1 (a free port), data-parallel over
# c10d/Gloo, and waits for them all. Exits non-zero when any rank fails (the others are stopped).
#   scripts/train_distributed.sh N [train flags ...]    e.g. 2 --variant probabilistic --preset fast
#     --out runs/x --steps 20000 --threads 1
#   scripts/train_distributed.sh --tool adapt N [adapt flags ...]   e.g. --tool adapt 2
#     --model models/default.pt --out runs/a --pairs L,R --steps 2000 --threads 1
# Each rank gets --world-size N --rank R --master 127.0.0.1:PORT after the given flags. The
# binary: $BAYES_STEREO_TRAIN (train) or $BAYES_STEREO_ADAPT (adapt), else the workspace's
# (build/.ws, or $BAYES_STEREO_WS).
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
TOOL=train
if [ "${1:-}" = "--tool" ]; then
  TOOL="${2:-}"
  shift 2 || true
fi
usage() {
  echo "usage: $0 [--tool train|adapt] N [flags of the tool ...]   (N >= 1 local ranks)" >&2
  exit 2
}
[ "$TOOL" = train ] || [ "$TOOL" = adapt ] || usage
if [ $# -lt 1 ] || ! [[ "$1" =~ ^[0-9]+$ ]] || [ "$1" -lt 1 ]; then usage; fi
N="$1"
shift
WS="${BAYES_STEREO_WS:-$ROOT/build/.ws}"
if [ "$TOOL" = train ]; then
  TRAIN="${BAYES_STEREO_TRAIN:-$WS/devel/lib/bayes_stereo/train}"
else
  TRAIN="${BAYES_STEREO_ADAPT:-$WS/devel/lib/bayes_stereo/adapt}"
fi
[ -x "$TRAIN" ] || { echo "train_distributed: no $TOOL binary at $TRAIN (build first)" >&2; exit 2; }
# A port the kernel just handed out and released: free unless another process races for it.
PORT="$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
declare -A rank_of=()  # live pid -> rank
stop_all() { for p in "${!rank_of[@]}"; do kill "$p" 2>/dev/null; done; }
trap 'stop_all; exit 130' INT TERM
for ((r = 0; r < N; r++)); do
  "$TRAIN" "$@" --world-size "$N" --rank "$r" --master "127.0.0.1:$PORT" &
  rank_of[$!]=$r
done
# The first rank to fail stops the rest (they would stop at their --dist-timeout anyway).
failed=0
while [ "${#rank_of[@]}" -gt 0 ]; do
  done_pid=""
  wait -n -p done_pid "${!rank_of[@]}"
  rc=$?
  [ -n "$done_pid" ] || break
  who="${rank_of[$done_pid]}"
  unset "rank_of[$done_pid]"
  if [ "$rc" -ne 0 ] && [ "$failed" -eq 0 ]; then
    echo "train_distributed: rank $who exited with status $rc; stopping the others" >&2
    failed=$rc
    stop_all
  fi
done
exit "$failed"
