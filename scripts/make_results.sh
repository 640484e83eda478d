#!/usr/bin/env bash
# Regenerates docs/results.md and docs/results/<set>/*.png: `evaluate` of the current checkpoints
# (models/*/checkpoint.pt, copied first: training rewrites them) on the shared validation sets
# (Middlebury 2001-2006, KITTI 2012, FlyingThings3D samples) and the synthetic test split.
#
# Knobs (environment): BAYES_STEREO_BIN (tool folder), DATA (shared data root), SAMPLES (T, 8),
# MB_LIMIT (Middlebury pairs, 0 = all 35), SYNTH_COUNT (synthetic test pairs, 20),
# CONV_T (convergence T list, on the first Middlebury pair), WORKERS, THREADS,
# SHIFTS (domain shifts run on Middlebury: evaluate --shifts; "" = none; default all five).
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
export PATH="/usr/bin:$PATH"
BIN="${BAYES_STEREO_BIN:-$ROOT/build/.ws/devel/lib/bayes_stereo}"
DATA="${DATA:-$ROOT/../shared/data}"
[ -d "$DATA" ] || DATA=/work/shared/data
SAMPLES="${SAMPLES:-8}"
MB_LIMIT="${MB_LIMIT:-0}"
SYNTH_COUNT="${SYNTH_COUNT:-20}"
CONV_T="${CONV_T:-1,2,4,8,16}"
WORKERS="${WORKERS:-1}"
THREADS="${THREADS:-2}"
SHIFTS="${SHIFTS-noise,blur,invert,flip,grey}"
OUT_MD="$ROOT/docs/results.md"
OUT_PNG="$ROOT/docs/results"
TMP="$(mktemp -d)"
trap 'rm -rf "$TMP"' EXIT

models=()
for m in fast_probabilistic_guided_window3 fast_probabilistic_guided fast_probabilistic \
  fast_gcnet_aleatoric fast_gcnet; do
  if [ -f "$ROOT/models/$m/checkpoint.pt" ]; then
    cp "$ROOT/models/$m/checkpoint.pt" "$TMP/$m.pt"
    models+=(--model "$TMP/$m.pt")
  fi
done
[ ${#models[@]} -gt 0 ] || { echo "make_results: no checkpoint under models/" >&2; exit 1; }

"$BIN/make_synthetic" --out "$TMP/synthetic_test" --count "$SYNTH_COUNT" --split test >/dev/null

# The networks compared (config/default.yaml's upsampling joint_bilateral; without the node's
# SGBM fusion, so that these rows compare the networks themselves).
common=(--samples "$SAMPLES" --workers "$WORKERS" --threads-per-worker "$THREADS" --panels 1
        --panel-width 640 --upsampling joint_bilateral)
run() {  # name kind root [extra flags...]
  local name="$1" kind="$2" root="$3"
  shift 3
  echo "make_results: $name" >&2
  "$BIN/evaluate" --dataset "$kind" --root "$root" "${models[@]}" "${common[@]}" \
    --out "$TMP/eval/$name" "$@" 2>"$TMP/$name.log"
}
shift_flags=()
[ -z "$SHIFTS" ] || shift_flags=(--shifts "$SHIFTS")
run middlebury2001 middlebury2001 "$DATA/middlebury_v2" --limit "$MB_LIMIT" --convergence \
  --convergence-samples "$CONV_T" "${shift_flags[@]}"
run kitti2012 kitti2012 "$DATA/kitti2012"
run flyingthings3d sceneflow "$DATA/flyingthings3d"
run synthetic_test synthetic "$TMP/synthetic_test"
# What the node publishes: the default model at the node's default pixel budget and at the
# pair's native size, scored at the pair's resolution with SGBM at native size; the previous
# default (no soft-argmin window, bilinear) beside it.
BUDGET="${BUDGET:-130000}"
native() {  # name model upsampling fusion kind root [extra flags...]
  local name="$1" model="$2" up="$3" fusion="$4" kind="$5" root="$6"
  shift 6
  echo "make_results: $name" >&2
  "$BIN/evaluate" --dataset "$kind" --root "$root" --model "$TMP/$model.pt" --samples "$SAMPLES" \
    --workers "$WORKERS" --threads-per-worker "$THREADS" --panels 0 --upsampling "$up" --scale 1 \
    --fusion "$fusion" --out "$TMP/native/$name" "$@" 2>"$TMP/$name.log"
}
# The default as the node runs it (config/default.yaml: joint_bilateral, sgbm_fusion with its
# default measurement variance, the fusion's defaults), the same without the fusion, and the
# previous default.
for m in fast_probabilistic_guided_window3:joint_bilateral:sgbm \
  fast_probabilistic_guided_window3:joint_bilateral:none fast_probabilistic_guided:bilinear:none; do
  IFS=: read -r mod up fusion <<<"$m"
  [ -f "$TMP/$mod.pt" ] || continue
  tag="$mod"
  [ "$fusion" = none ] || tag="${mod}+fusion"
  native "middlebury2001_budget_$tag" "$mod" "$up" "$fusion" middlebury2001 \
    "$DATA/middlebury_v2" --max-input-pixels "$BUDGET"
  native "middlebury2001_full_$tag" "$mod" "$up" "$fusion" middlebury2001 "$DATA/middlebury_v2"
  native "kitti2012_budget_$tag" "$mod" "$up" "$fusion" kitti2012 "$DATA/kitti2012" \
    --max-input-pixels "$BUDGET"
  native "kitti2012_full_$tag" "$mod" "$up" "$fusion" kitti2012 "$DATA/kitti2012"
done

rm -rf "$OUT_PNG"
mkdir -p "$OUT_PNG"
for d in "$TMP"/eval/*/; do
  name="$(basename "$d")"
  mkdir -p "$OUT_PNG/$name"
  # Qualitative panels of the probabilistic model only (keeps the PNGs under 3 MB in all).
  for f in "$d"*.png; do
    case "$(basename "$f")" in
      panel_*) [[ "$(basename "$f")" == panel_fast_probabilistic_* ]] || continue ;;
    esac
    cp "$f" "$OUT_PNG/$name/"
  done
done

python3 - "$TMP/eval" "$OUT_MD" "$SAMPLES" "$TMP/native" "$BUDGET" <<'EOF'
import glob, json, os, re, sys, subprocess
ev, out, samples, native, budget = sys.argv[1:6]
sets = ["middlebury2001", "kitti2012", "flyingthings3d", "synthetic_test"]
titles = {"middlebury2001": "Middlebury 2001-2006 (v2 evaluation set)",
          "kitti2012": "KITTI 2012 (2 training pairs)",
          "flyingthings3d": "FlyingThings3D cleanpass (4 frames)",
          "synthetic_test": "Synthetic test split (make_synthetic --split test)"}
S = {s: json.load(open(os.path.join(ev, s, "summary.json"))) for s in sets}
any_models = S["middlebury2001"]["models"]
rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                     cwd=os.path.dirname(out)).stdout.strip()
L = ["# Results: disparity error and uncertainty quality\n",
     "Generated by `scripts/make_results.sh` (commit %s): it copies the current checkpoints, "
     "runs `evaluate` on each set below and writes this page and `docs/results/<set>/*.png`. "
     "Do not edit by hand.\n" % rev,
     ("**These are early checkpoints of models still training** (steps below; the paper trains "
      "for far longer), so the absolute figures say little about the method yet.\n"
      if min(m["training_steps"] for m in S["middlebury2001"]["models"].values()) < 20000 else
      "The models ran at least the 20,000 steps the accuracy targets ask for (steps below, `models/README.md`); the paper trains "
      "~300,000 steps on a GPU, on FlyingThings3D rather than our generator.\n"),
     "| model | variant | training steps |", "|---|---|---|"]
for k, m in any_models.items():
    L.append("| `%s` | %s | %d |" % (k, m["variant"], m["training_steps"]))
L.append("")
# What the node publishes, at the camera's own resolution.
L += ["## What the node publishes, at the pair's own resolution\n",
      "Each pair scaled as the node scales it (`evaluate --max-input-pixels %s`, the node's "
      "default budget; or the pair at native size), the outputs brought back to the pair's size "
      "as the node does (`--upsampling`) and scored there, GT < 96 px; SGBM dense at native size "
      "in the same run. T = %s. Grid: the power ratio at the 2, 4 and 8 network-px periods of each "
      "map, the largest (~1 = none; disparity / aleatoric sigma / epistemic sigma). \"SGBM fusion\": "
      "the node's default `sgbm_fusion` (`docs/design.md`, \"Fusion with SGBM at the input's size\"); "
      "the rows without it show the network alone. The previous default is "
      "`fast_probabilistic_guided` (no soft-argmin window) with the bilinear upsampling it "
      "shipped with.\n" % (budget, samples),
      "| set | network input | model | upsampling | mean scale | >1 px % | >3 px % | MAE px | "
      "+-1 / +-2 sigma % | >3 px % at SGBM density | grid | ms/pair | SGBM dense >1 / >3 px %, "
      "MAE |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
def g(x): return "%.2f" % x["worst"] if x else "-"
for d in sorted(glob.glob(os.path.join(native, "*"))):
    n = json.load(open(os.path.join(d, "summary.json")))
    name = os.path.basename(d)
    sset, where = name.split("_")[0], name.split("_")[1]
    for k, m in n["models"].items():
        cc = m["calibration"]["combined"]
        sd = n["sgbm"]["dense"]
        L.append("| %s | %s | `%s` | %s | %.3f | %.2f | %.2f | %.3f | %.1f / %.1f | %.2f | %s / %s / %s "
                 "| %.0f | %.2f / %.2f, %.3f |" % (
                     titles.get(sset, sset).split(" (")[0], "budget %s px" % budget if where == "budget"
                     else "native size", k,
                     n["upsampling"] + (" + SGBM fusion" if n.get("sgbm_fusion") else ""),
                     m["mean_network_scale"],
                     m["bad1_percent"], m["bad3_percent"], m["mae_px"],
                     100 * cc["coverage_1sigma"], 100 * cc["coverage_2sigma"],
                     m["bad3_at_sgbm_density_percent"], g(m["grid"]["disparity"]),
                     g(m["grid"]["sigma_aleatoric"]), g(m["grid"]["sigma_epistemic"]),
                     m["ms_per_pair"], sd["bad1_percent"], sd["bad3_percent"], sd["mae_px"]))
L.append("")
# The accuracy targets, measured.
mb = S["middlebury2001"]
prob = [k for k, m in any_models.items() if m["variant"] == "probabilistic"]
det = [k for k, m in any_models.items() if m["variant"] == "gcnet"]
notes = []
L += ["## Accuracy targets, as measured here\n", "| target | measured | met |", "|---|---|---|"]
def row(t, v, ok): L.append("| %s | %s | %s |" % (t, v, "yes" if ok else "**no**"))
for p in prob:
    m = mb["models"][p]
    sd, sv = mb["sgbm"]["dense"], mb["sgbm"]["valid_only"]
    row("Middlebury: `%s` dense >3 px below SGBM dense" % p,
        "%.2f%% vs %.2f%%" % (m["bad3_percent"], sd["bad3_percent"]),
        m["bad3_percent"] < sd["bad3_percent"])
    row("Middlebury: `%s` >3 px at SGBM's density (%.1f%%) below SGBM valid-only" %
        (p, 100 * sv["density"]),
        "%.2f%% vs %.2f%%" % (m["bad3_at_sgbm_density_percent"], sv["bad3_percent"]),
        m["bad3_at_sgbm_density_percent"] < sv["bad3_percent"])
    row("Middlebury: `%s` combined-sigma AUC better than aleatoric-only" % p,
        "%.5f vs %.5f" % (m["auc_combined"], m["auc_aleatoric"]),
        m["auc_combined"] < m["auc_aleatoric"])
    row("Middlebury: `%s` combined-sigma AUC within 1.5x of optimum" % p,
        "ratio %.2f (AUC %.4f, optimum %.4f)" % (m["ratio_combined"], m["auc_combined"],
                                                  m["auc_optimum"]),
        m["ratio_combined"] <= 1.5)
    row("(context) Middlebury: `%s` combined-sigma AUC better than random order" % p,
        "%.4f vs %.4f" % (m["auc_combined"], m["auc_random"]),
        m["auc_combined"] < m["auc_random"])
    row("(context) Middlebury: `%s` epistemic-only AUC, ratio to optimum" % p,
        "AUC %.4f, ratio %.2f" % (m["auc_epistemic"], m["auc_epistemic"] / m["auc_optimum"]),
        m["auc_epistemic"] / m["auc_optimum"] <= 1.5)
    row("Middlebury: `%s` epistemic map not degenerate (mean > 0; ordering by it beats random)" % p,
        "mean %.3f px; AUC %.4f vs random %.4f" % (m["mean_sigma_epistemic_px"], m["auc_epistemic"],
                                                   m["auc_random"]),
        m["mean_sigma_epistemic_px"] > 0 and m["auc_epistemic"] < m["auc_random"])
    if m["bad3_percent"] > 50:
        notes.append("With a >3 px rate of %.0f%%, the optimum AUC eps + (1 - eps) ln(1 - eps) "
                     "lies close to the random-order AUC, so a ratio under 1.5 says little here: "
                     "compare the AUC with random order (the context row)." % m["bad3_percent"])
    real = {s: S[s]["models"][p]["mean_sigma_epistemic_px"] for s in
            ["middlebury2001", "kitti2012", "flyingthings3d"]}
    syn = S["synthetic_test"]["models"][p]["mean_sigma_epistemic_px"]
    row("`%s` mean epistemic sigma higher on the real sets than on the synthetic test split" % p,
        ", ".join("%s %.3f" % (s, v) for s, v in real.items()) + "; synthetic %.3f px" % syn,
        all(v > syn for s, v in real.items() if s != "flyingthings3d"))
    for d in det:
        md = mb["models"][d]
        row("Middlebury: `%s` MAE/RMSE no worse than deterministic `%s`" % (p, d),
            "MAE %.2f vs %.2f, RMSE %.2f vs %.2f px" % (m["mae_px"], md["mae_px"], m["rmse_px"],
                                                      md["rmse_px"]),
            m["mae_px"] <= md["mae_px"] and m["rmse_px"] <= md["rmse_px"])
    for d in [k for k, mm in any_models.items() if mm["variant"] == "gcnet_aleatoric"]:
        md = mb["models"][d]
        row("(context) Middlebury: `%s` MAE/RMSE no worse than `%s`" % (p, d),
            "MAE %.2f vs %.2f, RMSE %.2f vs %.2f px" % (m["mae_px"], md["mae_px"], m["rmse_px"],
                                                      md["rmse_px"]),
            m["mae_px"] <= md["mae_px"] and m["rmse_px"] <= md["rmse_px"])
for n in notes: L.append("\n" + n)
# The calibration and epistemic-scale targets, measured.
L += ["\n## Targets for the variances (variances that are variances), as measured here\n",
      "Predictive distribution: a Laplace with variance sigma^2 (nominal +-1 sigma 75.7%, "
      "+-2 sigma 94.1%); the shipped sigma includes the checkpoint's `sigma_scale` (1 when absent).\n",
      "| target | measured | met |", "|---|---|---|"]
for p in prob:
    m = mb["models"][p]
    if "calibration" not in m:
        continue
    cc = m["calibration"]["combined"]
    row("Middlebury: `%s` combined +-1 sigma and +-2 sigma coverage within 5 points of nominal "
        "(sigma_scale %.3f)" % (p, m.get("sigma_scale", 1.0)),
        "%.1f%% / %.1f%% (nominal %.1f%% / %.1f%%)" % (100 * cc["coverage_1sigma"],
                                                       100 * cc["coverage_2sigma"],
                                                       100 * cc["nominal_1sigma"],
                                                       100 * cc["nominal_2sigma"]),
        abs(cc["coverage_1sigma"] - cc["nominal_1sigma"]) <= 0.05 and
        abs(cc["coverage_2sigma"] - cc["nominal_2sigma"]) <= 0.05)
    syn = S["synthetic_test"]["models"][p]["mean_sigma_epistemic_px"]
    for s in ["middlebury2001", "kitti2012"]:
        v = S[s]["models"][p]["mean_sigma_epistemic_px"]
        row("`%s` mean epistemic sigma on %s above synthetic test" % (p, s),
            "%.4f vs %.4f px" % (v, syn), v > syn)
    for sh in ["noise", "invert"]:
        if sh in m.get("shifts", {}):
            r = m["shifts"][sh]["epistemic_ratio_to_clean"]
            row("Middlebury: `%s` mean epistemic sigma >= 2x clean under %s" % (p, sh),
                "%.2fx (%.4f vs %.4f px)" % (r, m["shifts"][sh]["mean_sigma_epistemic_px"],
                                             m["mean_sigma_epistemic_px"]), r >= 2.0)
    row("Middlebury: `%s` combined-sigma AUC at most 2.0x optimum and below aleatoric-only" % p,
        "ratio %.2f; AUC %.4f vs aleatoric %.4f" % (m["ratio_combined"], m["auc_combined"],
                                                   m["auc_aleatoric"]),
        m["ratio_combined"] <= 2.0 and m["auc_combined"] < m["auc_aleatoric"])
    if "ratio_combined_if_calibrated" in m:
        row("(context) Middlebury: `%s` combined-sigma ratio that a perfectly calibrated sigma "
            "of the same sharpness would reach, at most 2.0" % p,
            "ratio %.2f (expected >3 px %.1f%%)" % (m["ratio_combined_if_calibrated"],
                                                  100 * m["bad3_expected_if_calibrated"]),
            m["ratio_combined_if_calibrated"] <= 2.0)
L.append("\n(Real sets for the epistemic target: Middlebury and KITTI; FlyingThings3D is listed "
         "but is synthetic, the training domain of the paper.)\n")
for s in sets:
    txt = open(os.path.join(ev, s, "table.md")).read()
    txt = re.sub(r"^# evaluate: .*\n", "", txt)
    txt = re.sub(r"^- root: .*\n", "", txt, flags=re.M)
    for k in any_models:
        txt = txt.replace(os.path.join(os.path.dirname(ev), k + ".pt"), k)
    txt = txt.replace("](", "](results/%s/" % s).replace("\n## ", "\n### ")
    # Panels of the other models were not kept.
    txt = "\n".join(l for l in txt.split("\n")
                    if not (l.startswith("![](results/%s/panel_" % s) and
                            "panel_fast_probabilistic_" not in l))
    L.append("## %s\n" % titles[s])
    L.append(txt)
open(out, "w").write("\n".join(L) + "\n")
EOF
du -sh "$OUT_PNG" >&2
echo "make_results: wrote $OUT_MD" >&2
