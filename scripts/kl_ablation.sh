#!/usr/bin/env bash
# Ablation of the Bayesian knobs: for each model, mean epistemic sigma on synthetic val,
# Middlebury 2001-2006, KITTI 2012 and FlyingThings3D, the controlled domain shifts on Middlebury
# (evaluate --shifts), accuracy and calibration; one evaluate call per set (same SGBM rows).
#   scripts/kl_ablation.sh OUT.md NAME=RUN_DIR_OR_CKPT ...
# Knobs: BAYES_STEREO_BIN, DATA, SAMPLES (8), MB_LIMIT (0 = all 35), VAL_COUNT (20), THREADS (2).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
BIN="${BAYES_STEREO_BIN:-$ROOT/build/.ws/devel/lib/bayes_stereo}"
DATA="${DATA:-$ROOT/../shared/data}"
[ -d "$DATA" ] || DATA=/work/shared/data
OUT="$1"; shift
TMP="$(mktemp -d)"; trap 'rm -rf "$TMP"' EXIT
models=(); names=()
for spec in "$@"; do
  name="${spec%%=*}"; path="${spec#*=}"
  ckpt="$path"; [ -d "$path" ] && ckpt="$path/checkpoint.pt"
  cp "$ckpt" "$TMP/$name.pt"; models+=(--model "$TMP/$name.pt"); names+=("$name=$path")
done
common=(--samples "${SAMPLES:-8}" --workers 1 --threads-per-worker "${THREADS:-2}" --panels 0)
"$BIN/make_synthetic" --out "$TMP/val" --count "${VAL_COUNT:-20}" --split val >/dev/null
ev() { local name="$1"; shift; "$BIN/evaluate" "$@" "${models[@]}" "${common[@]}" --out "$TMP/$name" \
  2>"$TMP/$name.log" || { cat "$TMP/$name.log" >&2; exit 1; }; }
ev mb --dataset middlebury2001 --root "$DATA/middlebury_v2" --limit "${MB_LIMIT:-0}" --shifts all
ev kitti --dataset kitti2012 --root "$DATA/kitti2012"
ev ft3d --dataset sceneflow --root "$DATA/flyingthings3d"
ev val --dataset synthetic --root "$TMP/val"
python3 - "$TMP" "$OUT" "${names[@]}" <<'PY'
import json, os, sys
tmp, out, specs = sys.argv[1], sys.argv[2], sys.argv[3:]
S = {k: json.load(open(os.path.join(tmp, k, "summary.json"))) for k in ["mb", "kitti", "ft3d", "val"]}
def cmd(path):
    f = os.path.join(path, "command.txt")
    return open(f).read().strip() if os.path.isfile(f) else "(checkpoint %s)" % path
L = ["# Ablation of the Bayesian knobs\n",
     "Made by `scripts/kl_ablation.sh` (T=%s; Middlebury 2001-2006: %d pairs; KITTI 2012: %d; "
     "FlyingThings3D: %d; synthetic val split: %d). Mean epistemic sigma in px; shifts on Middlebury "
     "as evaluate --shifts all (ratio = shifted / clean mean epistemic sigma).\n" % (
        os.environ.get("SAMPLES", "8"), S["mb"]["pairs"], S["kitti"]["pairs"], S["ft3d"]["pairs"],
        S["val"]["pairs"]),
     "| run | synth val | Middlebury | KITTI | FT3D | noise | blur | invert | flip | MB >3 px | MB MAE px | MB +-1/2 sigma coverage (nominal 75.7/94.1) |",
     "|---|---|---|---|---|---|---|---|---|---|---|---|"]
for spec in specs:
    name, path = spec.split("=", 1)
    e = {k: S[k]["models"][name]["mean_sigma_epistemic_px"] for k in S}
    m = S["mb"]["models"][name]
    sh = m.get("shifts", {})
    def ratio(k): return "%.2fx" % sh[k]["epistemic_ratio_to_clean"] if k in sh else "-"
    cal = m.get("calibration", {}).get("combined")
    cov = "%.1f%% / %.1f%%" % (100 * cal["coverage_1sigma"], 100 * cal["coverage_2sigma"]) if cal else "-"
    L.append("| `%s` | %.4f | %.4f | %.4f | %.4f | %s | %s | %s | %s | %.2f%% | %.2f | %s |" % (
        name, e["val"], e["mb"], e["kitti"], e["ft3d"], ratio("noise"), ratio("blur"),
        ratio("invert"), ratio("flip"), m["bad3_percent"], m["mae_px"], cov))
L.append("\n## Commands\n")
for spec in specs:
    name, path = spec.split("=", 1)
    L.append("- `%s`: `%s`" % (name, cmd(path)))
open(out, "w").write("\n".join(L) + "\n")
print("kl_ablation: wrote " + out)
PY
