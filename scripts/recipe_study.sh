#!/usr/bin/env bash
# Evaluates the runs of a recipe / ablation study in one `evaluate` call per set (same SGBM rows)
# and writes a markdown table: synthetic-val figures from each run's val_log.csv, Middlebury
# 2001-2006 (and KITTI 2012 when KITTI=1) figures from evaluate's summary.json.
#   scripts/recipe_study.sh OUT.md "TITLE" NAME=RUN_DIR_OR_CKPT ...
# A RUN_DIR holds checkpoint.pt, command.txt, val_log.csv (as `train` writes them).
# Knobs: BAYES_STEREO_BIN, DATA, SAMPLES (8), MB_LIMIT (0 = all 35), KITTI (0/1), THREADS (2).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
BIN="${BAYES_STEREO_BIN:-$ROOT/build/.ws/devel/lib/bayes_stereo}"
DATA="${DATA:-$ROOT/../shared/data}"
[ -d "$DATA" ] || DATA=/work/shared/data
OUT="$1"; TITLE="$2"; shift 2
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
models=(); names=()
for spec in "$@"; do
  name="${spec%%=*}"; path="${spec#*=}"
  ckpt="$path"; [ -d "$path" ] && ckpt="$path/checkpoint.pt"
  cp "$ckpt" "$TMP/$name.pt"
  models+=(--model "$TMP/$name.pt"); names+=("$name=$path")
done
common=(--samples "${SAMPLES:-8}" --workers 1 --threads-per-worker "${THREADS:-2}" --panels 0)
"$BIN/evaluate" --dataset middlebury2001 --root "$DATA/middlebury_v2" --limit "${MB_LIMIT:-0}" \
  "${models[@]}" "${common[@]}" --out "$TMP/mb" 2>"$TMP/mb.log" || { cat "$TMP/mb.log" >&2; exit 1; }
if [ "${KITTI:-0}" = 1 ]; then
  "$BIN/evaluate" --dataset kitti2012 --root "$DATA/kitti2012" "${models[@]}" "${common[@]}" \
    --out "$TMP/kitti" 2>"$TMP/kitti.log" || { cat "$TMP/kitti.log" >&2; exit 1; }
fi
python3 - "$TMP" "$OUT" "$TITLE" "${names[@]}" <<'PY'
import json, os, sys
tmp, out, title, specs = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
mb = json.load(open(os.path.join(tmp, "mb", "summary.json")))
kitti = None
if os.path.exists(os.path.join(tmp, "kitti", "summary.json")):
    kitti = json.load(open(os.path.join(tmp, "kitti", "summary.json")))
def val(path):
    f = os.path.join(path, "val_log.csv")
    if not os.path.isfile(f): return None
    rows = [l.strip().split(",") for l in open(f) if l[0].isdigit()]
    return rows[-1] if rows else None
def cmd(path):
    f = os.path.join(path, "command.txt")
    return open(f).read().strip() if os.path.isfile(f) else "(checkpoint %s)" % path
L = ["# " + title + "\n",
     "Made by `scripts/recipe_study.sh` (T=%s, Middlebury 2001-2006: %d pairs%s). Synthetic val: "
     "20 pairs of the val split at the run's last step, mean weights (`val_log.csv`). SGBM in the "
     "same run: dense >3 px %.2f%%, MAE %.2f px; valid-only %.2f%% at %.1f%% density.\n" % (
        os.environ.get("SAMPLES", "8"), mb.get("pairs", 0),
        ", KITTI 2012 (scale 0.5)" if kitti else "",
        mb["sgbm"]["dense"]["bad3_percent"], mb["sgbm"]["dense"]["mae_px"],
        mb["sgbm"]["valid_only"]["bad3_percent"], 100 * mb["sgbm"]["valid_only"]["density"])]
hdr = "| run | steps | val EPE px | val >3 px | MB >3 px | MB MAE px | MB >3 px at SGBM density | MB AUC combined (opt.) | MB mean epi sigma px |"
if kitti: hdr += " KITTI >3 px | KITTI MAE px |"
L += [hdr, "|" + "---|" * (hdr.count("|") - 1)]
for spec in specs:
    name, path = spec.split("=", 1)
    m = mb["models"][name]
    v = val(path)
    r = "| `%s` | %d | %s | %s | %.2f%% | %.2f | %.2f%% | %.4f (%.4f) | %.3f |" % (
        name, m["training_steps"], "%.2f" % float(v[1]) if v else "-",
        "%.1f%%" % (100 * float(v[3])) if v else "-", m["bad3_percent"], m["mae_px"],
        m["bad3_at_sgbm_density_percent"], m["auc_combined"], m["auc_optimum"],
        m["mean_sigma_epistemic_px"])
    if kitti:
        k = kitti["models"][name]
        r += " %.2f%% | %.2f |" % (k["bad3_percent"], k["mae_px"])
    L.append(r)
if kitti:
    L.append("\nKITTI SGBM dense in the same run: >3 px %.2f%%, MAE %.2f px.\n" % (
        kitti["sgbm"]["dense"]["bad3_percent"], kitti["sgbm"]["dense"]["mae_px"]))
L.append("\n## Commands\n")
for spec in specs:
    name, path = spec.split("=", 1)
    L.append("- `%s`: `%s`" % (name, cmd(path)))
open(out, "w").write("\n".join(L) + "\n")
print("recipe_study: wrote " + out)
PY
