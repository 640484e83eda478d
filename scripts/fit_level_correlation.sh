#!/usr/bin/env bash
# Fits the propagation mode's level correlation (docs/propagation.md) on the synthetic val split,
# never on an evaluation set: for each L it runs `evaluate --fidelity` (propagation against MC
# with T = 64) and prints L, the pooled pixel-wise Pearson correlation of the epistemic sigma
# with MC T=64, and the combined-sigma sparsification AUC over MC T=8's. The L of the highest
# Pearson is the fit (kDefaultPropagationLevelCorrelation in stereo_model.hpp).
#
# Environment: MODEL (default models/fast_probabilistic_guided.pt), COUNT (val pairs, 30),
# LEVELS (the L to try, "0 2 4 8 12 16 24"), OUT (working folder, /tmp/fit_level_correlation).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
BIN="$ROOT/build/.ws/devel/lib/bayes_stereo"
MODEL="${MODEL:-$ROOT/models/fast_probabilistic_guided.pt}"
COUNT="${COUNT:-30}"
LEVELS="${LEVELS:-0 2 4 8 12 16 24}"
OUT="${OUT:-/tmp/fit_level_correlation}"
[ -x "$BIN/evaluate" ] || { echo "fit_level_correlation: build first (scripts/build.sh)" >&2; exit 1; }
export MALLOC_MMAP_MAX_="${MALLOC_MMAP_MAX_:-0}" MALLOC_TRIM_THRESHOLD_="${MALLOC_TRIM_THRESHOLD_:-4000000000}"
rm -rf "$OUT"
mkdir -p "$OUT"
"$BIN/make_synthetic" --out "$OUT/val" --count "$COUNT" --split val >/dev/null
echo "| L (head levels) | Pearson epistemic sigma vs MC T=64 | AUC combined / MC T=8 |"
echo "|---|---|---|"
for l in $LEVELS; do
  "$BIN/evaluate" --dataset synthetic --root "$OUT/val" --model "$MODEL" --samples 1 --panels 0 \
    --fidelity --fidelity-samples 8,64 --propagation-correlation "$l" --out "$OUT/L$l" \
    >"$OUT/L$l.log" 2>&1 || { echo "fit_level_correlation: evaluate failed, see $OUT/L$l.log" >&2; exit 1; }
  /usr/bin/python3 - "$OUT/L$l/summary.json" "$l" <<'EOF'
import json, sys
j = json.load(open(sys.argv[1]))
for name, m in j["models"].items():
    rows = m.get("fidelity", [])
    prop = [f for f in rows if f["mode"] == "propagation"][0]
    mc = [f for f in rows if f["mode"] != "propagation"][0]  # the smallest T
    ratio = prop["auc_combined"] / mc["auc_combined"] if mc["auc_combined"] > 0 else 0.0
    print("| %s | %.3f | %.3f |" % (sys.argv[2], prop["pearson_epistemic_sigma"], ratio))
EOF
done
