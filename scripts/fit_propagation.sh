#!/usr/bin/env bash
# Fits the propagation mode's two constants (docs/propagation.md) on the synthetic val split,
# never on an evaluation set:
# 1. the level correlation L: for each L, `evaluate --fidelity` (propagation against MC with
#    T = 64, variance scale 1) prints L, the pooled pixel-wise Pearson correlation of the
#    epistemic sigma with MC T=64, and the combined-sigma sparsification AUC over MC T=8's. The L
#    of the highest Pearson is the fit (kDefaultPropagationLevelCorrelation in stereo_model.hpp);
# 2. the variance scale K at L = FIT_L: MC T=64's epistemic variance summed over every pixel of
#    the val pairs, over the propagated one's with K = 1 (`infer`; kDefaultPropagationVarianceScale).
#
# Environment: MODEL (default models/fast_probabilistic_guided.pt), COUNT (val pairs, 30),
# LEVELS (the L to try, "0 2 4 8 12 16 24"), FIT_L (8), OUT (working folder, /tmp/fit_propagation).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BIN="$ROOT/build/.ws/devel/lib/bayes_stereo"
MODEL="${MODEL:-$ROOT/models/fast_probabilistic_guided.pt}"
COUNT="${COUNT:-30}"
LEVELS="${LEVELS:-0 2 4 8 12 16 24}"
FIT_L="${FIT_L:-8}"
OUT="${OUT:-/tmp/fit_propagation}"
fail() {
  echo "fit_propagation: $1" >&2
  exit 1
}
[ -x "$BIN/evaluate" ] || fail "build first (scripts/build.sh)"
# Its second step reads the maps with numpy, which scripts/setup.sh does not install.
/usr/bin/python3 -c "import numpy" 2>/dev/null ||
  fail "needs numpy for /usr/bin/python3: apt-get install python3-numpy"
export MALLOC_MMAP_MAX_="${MALLOC_MMAP_MAX_:-0}" MALLOC_TRIM_THRESHOLD_="${MALLOC_TRIM_THRESHOLD_:-4000000000}"
rm -rf "$OUT"
mkdir -p "$OUT"
"$BIN/make_synthetic" --out "$OUT/val" --count "$COUNT" --split val >/dev/null

echo "| L (head levels) | Pearson epistemic sigma vs MC T=64 | AUC combined / MC T=8 |"
echo "|---|---|---|"
for l in $LEVELS; do
  "$BIN/evaluate" --dataset synthetic --root "$OUT/val" --model "$MODEL" --samples 1 --panels 0 \
    --fidelity --fidelity-samples 8,64 --propagation-correlation "$l" \
    --propagation-variance-scale 1 --out "$OUT/L$l" >"$OUT/L$l.log" 2>&1 ||
    fail "evaluate failed, see $OUT/L$l.log"
  /usr/bin/python3 - "$OUT/L$l/summary.json" "$l" <<'PY'
import json, sys
j = json.load(open(sys.argv[1]))
for name, m in j["models"].items():
    rows = m.get("fidelity", [])
    prop = [f for f in rows if f["mode"] == "propagation"][0]
    mc = [f for f in rows if f["mode"] != "propagation"][0]  # the smallest T
    ratio = prop["auc_combined"] / mc["auc_combined"] if mc["auc_combined"] > 0 else 0.0
    print("| %s | %.3f | %.3f |" % (sys.argv[2], prop["pearson_epistemic_sigma"], ratio))
PY
done

for d in "$OUT"/val/*/; do
  n="$(basename "$d")"
  "$BIN/infer" --left "$d/left.png" --right "$d/right.png" --model "$MODEL" --samples 64 --seed 1 \
    --out "$OUT/maps/$n/mc64" >/dev/null 2>&1 || fail "infer (MC) failed on $n"
  "$BIN/infer" --left "$d/left.png" --right "$d/right.png" --model "$MODEL" \
    --uncertainty-mode propagation --propagation-correlation "$FIT_L" \
    --propagation-variance-scale 1 --out "$OUT/maps/$n/prop" >/dev/null 2>&1 ||
    fail "infer (propagation) failed on $n"
done
/usr/bin/python3 - "$OUT/maps" "$FIT_L" <<'PY'
import glob, os, sys
import numpy as np
def pfm(path):
    with open(path, "rb") as f:
        f.readline()
        f.readline()
        scale = float(f.readline())
        return np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4").astype(np.float64)
mc = prop = 0.0
for d in sorted(glob.glob(os.path.join(sys.argv[1], "*"))):
    mc += pfm(os.path.join(d, "mc64", "epistemic_variance.pfm")).sum()
    prop += pfm(os.path.join(d, "prop", "epistemic_variance.pfm")).sum()
print("variance scale at L = %s: %.2f (MC T=64 over propagation, pooled over the pixels)" %
      (sys.argv[2], mc / prop))
PY
