#!/usr/bin/env bash
# The fuzz corpus: malformed checkpoints, PFM/PNG/calib.txt files and CLI flags through
# the tools. Each case expects its exact exit code and, for an error, exactly one line on stderr,
# under a 4 GB address-space cap and a timeout. A case found once stays here for good.
#
# fuzz_corpus.sh BIN_DIR [CASE_FILTER]   (BIN_DIR holds infer, evaluate, benchmark, make_synthetic)
# Prints one line per case and "fuzz corpus: N passed, M failed"; exits 1 on any failure.
set -uo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
BIN="${1:?usage: fuzz_corpus.sh BIN_DIR [FILTER]}"
FILTER="${2:-}"
MEM_KB="${BAYES_FUZZ_MEM_KB:-4000000}"  # ulimit -v: 4 GB
TIMEOUT="${BAYES_FUZZ_TIMEOUT:-60}"     # s per case
# Sanitizer builds reserve terabytes of address space: the cap cannot apply to them.
[ -n "${BAYES_FUZZ_NO_MEM_CAP:-}" ] && MEM_KB=unlimited
export OPENBLAS_NUM_THREADS=1
C="$(mktemp -d /tmp/bayes_fuzz.XXXXXX)"
trap 'rm -rf "$C"' EXIT
python3 "$ROOT/test/fuzz/make_corpus.py" "$C" "$ROOT/models/fast_gcnet/checkpoint.pt" \
  "$ROOT/models/fast_probabilistic.pt" || { echo "fuzz corpus: cannot generate the corpus"; exit 1; }
OUT="$C/out"
passed=0
failed=0
failures=()

# case NAME EXPECTED_RC NEEDLE TOOL ARGS...: NEEDLE must appear in the one stderr line ("" = any).
case_() {
  local name="$1" want="$2" needle="$3"
  shift 3
  [ -n "$FILTER" ] && [[ "$name" != *$FILTER* ]] && return 0
  local t0=$SECONDS rc lines
  (ulimit -v "$MEM_KB"; exec timeout -k 5 "$TIMEOUT" "$@") >"$C/stdout" 2>"$C/stderr" </dev/null
  rc=$?
  # evaluate's progress lines ("evaluate: 3/10 scene") are not errors: the error is the one other.
  lines=$(grep -cvE '^evaluate: [0-9]+/[0-9]+ |^evaluate: convergence ' "$C/stderr")
  local ok=1 why=""
  if [ "$rc" -ne "$want" ]; then ok=0; why="exit $rc, expected $want"; fi
  if [ "$want" -ne 0 ] && [ "$lines" -ne 1 ]; then ok=0; why="$why; $lines stderr lines, expected 1"; fi
  if [ -n "$needle" ] && ! grep -qF -- "$needle" "$C/stderr"; then ok=0; why="$why; stderr lacks '$needle'"; fi
  if [ "$ok" -eq 1 ]; then
    passed=$((passed + 1))
    echo "ok   $name (exit $rc, $((SECONDS - t0)) s): $(head -c 200 "$C/stderr" | head -1)"
  else
    failed=$((failed + 1))
    failures+=("$name")
    echo "FAIL $name: $why"
    head -c 2000 "$C/stderr" | sed 's/^/     | /'
  fi
}

I="$BIN/infer"
E="$BIN/evaluate"
B="$BIN/benchmark"
M="$BIN/make_synthetic"
P=(--left "$C/left.png" --right "$C/right.png" --out "$OUT" --samples 2 --workers 1)
G="$ROOT/models/fast_gcnet/checkpoint.pt"

# --- checkpoints (through infer, as a user would meet them) ---
case_ ck_ok 0 "" "$I" "${P[@]}" --model "$C/ck_ok.pt"
case_ ck_zero_length_record 2 "zero-length" "$I" "${P[@]}" --model "$C/ck_zero_length_record.pt"
case_ ck_prob_zero_length_record 2 "zero-length" "$I" "${P[@]}" --model "$C/ck_prob_zero_length_record.pt"
case_ ck_short_record 2 "truncated" "$I" "${P[@]}" --model "$C/ck_short_record.pt"
case_ ck_nan_weights 2 "non-finite" "$I" "${P[@]}" --model "$C/ck_nan_weights.pt"
case_ ck_inf_weight 2 "non-finite" "$I" "${P[@]}" --model "$C/ck_inf_weight.pt"
case_ ck_max_disparity_100000 2 "max_disparity = 100000" "$I" "${P[@]}" --model "$C/ck_max_disparity_100000.pt"
case_ ck_inflated_features 2 "features = 512" "$I" "${P[@]}" --model "$C/ck_inflated_features.pt"
case_ ck_inflated_within_bounds 2 "has shape" "$I" "${P[@]}" --model "$C/ck_inflated_within_bounds.pt"
case_ ck_residual_blocks_0 2 "does not have" "$I" "${P[@]}" --model "$C/ck_residual_blocks_0.pt"
case_ ck_residual_blocks_8 2 "has no record" "$I" "${P[@]}" --model "$C/ck_residual_blocks_8.pt"
case_ ck_hourglass_levels_9 2 "hourglass_levels" "$I" "${P[@]}" --model "$C/ck_hourglass_levels_9.pt"
case_ ck_refine_blocks_99 2 "refine_blocks" "$I" "${P[@]}" --model "$C/ck_refine_blocks_99.pt"
case_ ck_refine_blocks_2 2 "has no record 'refine" "$I" "${P[@]}" --model "$C/ck_refine_blocks_2.pt"
case_ ck_refine_blocks_text 2 "malformed" "$I" "${P[@]}" --model "$C/ck_refine_blocks_text.pt"
case_ ck_negative_features 2 "features" "$I" "${P[@]}" --model "$C/ck_negative_features.pt"
case_ ck_variant_probabilistic 2 "has no record" "$I" "${P[@]}" --model "$C/ck_variant_probabilistic.pt"
case_ ck_format_version_2 2 "format version 2" "$I" "${P[@]}" --model "$C/ck_format_version_2.pt"
case_ ck_metadata_not_json 2 "malformed metadata" "$I" "${P[@]}" --model "$C/ck_metadata_not_json.pt"
case_ ck_level_correlation_negative 2 "propagation_level_correlation -3" "$I" "${P[@]}" --model "$C/ck_level_correlation_negative.pt"
case_ ck_variance_scale_zero 2 "propagation_variance_scale 0" "$I" "${P[@]}" --model "$C/ck_variance_scale_zero.pt"
case_ flag_propagation_variance_scale_zero 2 "--propagation-variance-scale" "$I" "${P[@]}" --model "$G" --propagation-variance-scale 0
case_ ck_level_correlation_text 2 "malformed metadata" "$I" "${P[@]}" --model "$C/ck_level_correlation_text.pt"
case_ flag_propagation_correlation_negative 2 "--propagation-correlation" "$I" "${P[@]}" --model "$G" --propagation-correlation -1
case_ ck_options_missing 2 "malformed metadata" "$I" "${P[@]}" --model "$C/ck_options_missing.pt"
case_ ck_no_records 2 "" "$I" "${P[@]}" --model "$C/ck_no_records.pt"
case_ ck_truncated_file 2 "not a readable" "$I" "${P[@]}" --model "$C/ck_truncated_file.pt"
case_ ck_empty_file 2 "not a readable" "$I" "${P[@]}" --model "$C/ck_empty_file.pt"
case_ ck_garbage 2 "not a readable" "$I" "${P[@]}" --model "$C/ck_garbage.pt"
case_ ck_missing 2 "does not exist" "$I" "${P[@]}" --model "$C/no_such_model.pt"
case_ ck_folder 2 "not a file" "$I" "${P[@]}" --model "$C"
case_ ck_eval_zero_length_record 2 "zero-length" "$E" --dataset middlebury2014 --root "$C/mb_ok" \
  --out "$OUT" --samples 1 --workers 1 --scale 1 --model "$C/ck_zero_length_record.pt"
case_ ck_bench_nan_weights 2 "non-finite" "$B" --model "$C/ck_nan_weights.pt" --sizes 128x64 \
  --samples 1 --workers 1 --repeats 1 --no-rss

# --- random: specs ---
case_ spec_features_abc 2 "features=abc" "$I" "${P[@]}" --model random:gcnet:tiny:0:features=abc
case_ spec_features_overflow 2 "features=99999999999" "$I" "${P[@]}" --model random:gcnet:tiny:0:features=99999999999
case_ spec_max_disparity_100000 2 "max_disparity" "$I" "${P[@]}" --model random:gcnet:tiny:0:max_disparity=100000
case_ spec_unknown_key 2 "bad override" "$I" "${P[@]}" --model random:gcnet:tiny:0:bogus=1
case_ spec_bad_seed 2 "seed" "$I" "${P[@]}" --model random:gcnet:tiny:x
case_ spec_bad_variant 2 "unknown variant" "$I" "${P[@]}" --model random:bogus:tiny

# --- PNG inputs ---
case_ png_truncated 2 "truncated.png" "$I" --left "$C/truncated.png" --right "$C/right.png" --out "$OUT" --model "$G"
case_ png_garbage 2 "garbage.png" "$I" --left "$C/garbage.png" --right "$C/right.png" --out "$OUT" --model "$G"
case_ png_missing 2 "does not exist" "$I" --left "$C/nope.png" --right "$C/right.png" --out "$OUT" --model "$G"
case_ png_size_mismatch 2 "96x64" "$I" --left "$C/left.png" --right "$C/small.png" --out "$OUT" --model "$G"
case_ png_huge_10000x10000 2 "fits" "$I" --left "$C/huge.png" --right "$C/huge.png" --out "$OUT" --model "$G"
case_ png_colour_gt 2 "channels" "$I" "${P[@]}" --model "$G" --gt "$C/gt_colour.png"

# --- PFM ground truth ---
case_ pfm_ok 0 "" "$I" "${P[@]}" --model "$G" --gt "$C/gt.pfm"
case_ pfm_crlf 0 "" "$I" "${P[@]}" --model "$G" --gt "$C/gt_crlf.pfm"
case_ pfm_all_nan 2 "no valid pixel" "$I" "${P[@]}" --model "$G" --gt "$C/gt_nan.pfm"
case_ pfm_all_negative 2 "no valid pixel" "$I" "${P[@]}" --model "$G" --gt "$C/gt_negative.pfm"
case_ pfm_colour 2 "channels" "$I" "${P[@]}" --model "$G" --gt "$C/gt_colour.pfm"
case_ pfm_huge_colour_header 2 "65536x65536x3" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_huge_colour.pfm"
case_ pfm_huge_grey_header 2 "truncated" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_huge_grey.pfm"
case_ pfm_truncated 2 "truncated" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_truncated.pfm"
case_ pfm_bad_magic 2 "not a PFM" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_bad_magic.pfm"
case_ pfm_zero_size 2 "invalid PFM header" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_zero_size.pfm"
case_ pfm_negative_size 2 "invalid PFM header" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_negative_size.pfm"
case_ pfm_overflow_size 2 "PFM" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_overflow_size.pfm"
case_ pfm_zero_scale 2 "invalid PFM header" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_zero_scale.pfm"
case_ pfm_no_line_end 2 "PFM" "$I" "${P[@]}" --model "$G" --gt "$C/pfm_no_line_end.pfm"

# --- Middlebury 2014 folders (calib.txt, GT) through evaluate ---
EV=(--dataset middlebury2014 --out "$OUT" --samples 1 --workers 1 --scale 1 --model "$G" --panels 0)
case_ mb_ok 0 "" "$E" "${EV[@]}" --root "$C/mb_ok"
case_ mb_gt_nan 2 "no ground-truth pixel" "$E" "${EV[@]}" --root "$C/mb_gt_nan"
case_ mb_gt_negative 2 "no ground-truth pixel" "$E" "${EV[@]}" --root "$C/mb_gt_negative"
case_ mb_gt_colour 2 "colour PFM" "$E" "${EV[@]}" --root "$C/mb_gt_colour"
case_ mb_gt_huge_header 2 "truncated" "$E" "${EV[@]}" --root "$C/mb_gt_huge_header"
case_ mb_calib_no_ndisp 2 "ndisp" "$E" "${EV[@]}" --root "$C/mb_calib_no_ndisp"
case_ mb_calib_ndisp_huge 2 "ndisp" "$E" "${EV[@]}" --root "$C/mb_calib_ndisp_huge"
case_ mb_calib_width_mismatch 2 "width=640" "$E" "${EV[@]}" --root "$C/mb_calib_width_mismatch"
case_ mb_calib_bad_matrix 2 "cam0" "$E" "${EV[@]}" --root "$C/mb_calib_bad_matrix"
case_ mb_calib_nan 2 "baseline" "$E" "${EV[@]}" --root "$C/mb_calib_nan"
case_ mb_calib_binary 2 "calib.txt" "$E" "${EV[@]}" --root "$C/mb_calib_binary"
case_ mb_root_missing 2 "not a folder" "$E" "${EV[@]}" --root "$C/no_such_root"

# --- infer flags ---
case_ infer_workers_0 2 "--workers 0" "$I" "${P[@]}" --model "$G" --workers 0
case_ infer_workers_negative 2 "--workers -3" "$I" "${P[@]}" --model "$G" --workers -3
case_ infer_threads_0 2 "--threads-per-worker 0" "$I" "${P[@]}" --model "$G" --threads-per-worker 0
case_ infer_samples_0 2 "--samples 0" "$I" "${P[@]}" --model "$G" --samples 0
case_ infer_samples_4294967297 2 "--samples 4294967297" "$I" "${P[@]}" --model "$G" --samples 4294967297
case_ infer_samples_overflow 2 "not an integer" "$I" "${P[@]}" --model "$G" --samples 99999999999999999999
case_ infer_scale_1e-9 2 "--scale 1e-9" "$I" "${P[@]}" --model "$G" --scale 1e-9
case_ infer_scale_nan 2 "--scale nan" "$I" "${P[@]}" --model "$G" --scale nan
case_ infer_scale_2 2 "--scale 2" "$I" "${P[@]}" --model "$G" --scale 2
case_ infer_scale_too_small_for_image 2 "at least 16 px" "$I" "${P[@]}" --model "$G" --scale 0.2
case_ infer_gt_scale_0 2 "--gt-scale 0" "$I" "${P[@]}" --model "$G" --gt "$C/gt.pfm" --gt-scale 0
case_ infer_gt_scale_inf 2 "--gt-scale inf" "$I" "${P[@]}" --model "$G" --gt "$C/gt.pfm" --gt-scale inf
case_ infer_seed_negative 2 "--seed -1" "$I" "${P[@]}" --model "$G" --seed -1
case_ infer_budget_0 2 "--memory-budget-gb 0" "$I" "${P[@]}" --model "$G" --memory-budget-gb 0
case_ infer_budget_tiny 2 "fits" "$I" "${P[@]}" --model "$G" --memory-budget-gb 0.1 --workers 64
case_ infer_out_unwritable 2 "--out" "$I" "${P[@]}" --model "$G" --out /dev/null/sub
case_ infer_out_is_file 2 "--out" "$I" "${P[@]}" --model "$G" --out "$C/left.png"
case_ infer_unknown_flag 2 "unknown argument" "$I" "${P[@]}" --model "$G" --bogus
case_ infer_missing_value 2 "needs a value" "$I" "${P[@]}" --model
case_ infer_missing_model 2 "--model" "$I" "${P[@]}"

# --- evaluate flags ---
case_ eval_workers_0 2 "--workers 0" "$E" "${EV[@]}" --root "$C/mb_ok" --workers 0
case_ eval_steps_2000000000 2 "--steps 2000000000" "$E" "${EV[@]}" --root "$C/mb_ok" --steps 2000000000
case_ eval_limit_negative 2 "--limit -1" "$E" "${EV[@]}" --root "$C/mb_ok" --limit -1
case_ eval_samples_0 2 "--samples 0" "$E" "${EV[@]}" --root "$C/mb_ok" --samples 0
case_ eval_scale_1e-9 2 "--scale 1e-9" "$E" "${EV[@]}" --root "$C/mb_ok" --scale 1e-9
case_ eval_convergence_samples_empty 2 "--convergence-samples" "$E" "${EV[@]}" --root "$C/mb_ok" --convergence-samples ""
case_ eval_convergence_samples_0 2 "--convergence-samples" "$E" "${EV[@]}" --root "$C/mb_ok" --convergence-samples 1,0
case_ eval_panel_width_10 2 "--panel-width 10" "$E" "${EV[@]}" --root "$C/mb_ok" --panel-width 10
case_ eval_max_disparity_0 2 "--max-disparity 0" "$E" "${EV[@]}" --root "$C/mb_ok" --max-disparity 0
case_ eval_out_unwritable 2 "--out" "$E" "${EV[@]}" --root "$C/mb_ok" --out /dev/null/sub
case_ eval_unknown_dataset 2 "unknown dataset kind" "$E" --dataset bogus --root "$C/mb_ok" --out "$OUT" --model "$G"

# --- benchmark flags ---
BQ=(--model "$G" --no-rss --repeats 1 --samples 1 --workers 1)
case_ bench_workers_0 2 "--workers" "$B" "${BQ[@]}" --sizes 128x64 --workers 0
case_ bench_repeats_0 2 "--repeats 0" "$B" "${BQ[@]}" --sizes 128x64 --repeats 0
case_ bench_sizes_empty 2 "--sizes" "$B" "${BQ[@]}" --sizes ""
case_ bench_rss_probe_sizes_empty 2 "--sizes" "$B" --rss-probe --sizes ""
case_ bench_sizes_10x10 2 "--sizes" "$B" "${BQ[@]}" --sizes 10x10
case_ bench_sizes_narrower_than_sgbm_range 2 "for the SGBM anchor" "$B" "${BQ[@]}" --sizes 64x48
case_ bench_sizes_sgbm_range_edge 2 "for the SGBM anchor" "$B" "${BQ[@]}" --sizes 96x64
case_ bench_sizes_huge 2 "--sizes" "$B" "${BQ[@]}" --sizes 100000x100000
case_ bench_sizes_garbage 2 "--sizes" "$B" "${BQ[@]}" --sizes 128x64x
case_ bench_sizes_over_budget 2 "fits" "$B" "${BQ[@]}" --sizes 4096x4096 --memory-budget-gb 1
case_ bench_samples_0 2 "--samples" "$B" "${BQ[@]}" --sizes 128x64 --samples 0
case_ bench_threads_negative 2 "--threads-per-worker" "$B" "${BQ[@]}" --sizes 128x64 --threads-per-worker -1
case_ bench_train_steps_negative 2 "--train-steps" "$B" "${BQ[@]}" --sizes 128x64 --train-steps -5
case_ bench_write_unwritable 2 "--write" "$B" "${BQ[@]}" --sizes 128x64 --write /dev/null/x.md
printf '# Benchmarks\n\nA page written by hand.\n' >"$C/foreign.md"
case_ bench_write_foreign_page 2 "refusing to overwrite" "$B" "${BQ[@]}" --sizes 128x64 --write "$C/foreign.md"
# Its own page (the header's "Measured <date>. Made by `benchmark ...") is rewritten.
rm -f "$C/own.md"
case_ bench_write_new_page 0 "" "$B" "${BQ[@]}" --sizes 128x64 --write "$C/own.md"
case_ bench_write_own_page_again 0 "" "$B" "${BQ[@]}" --sizes 128x64 --write "$C/own.md"
case_ bench_model_missing 2 "does not exist" "$B" "${BQ[@]}" --sizes 128x64 --model "$C/nope.pt"

# --- make_synthetic flags ---
case_ synth_width_huge 2 "width" "$M" --out "$OUT/s" --count 1 --width 1048576
case_ synth_count_0 2 "--count" "$M" --out "$OUT/s" --count 0
case_ synth_count_abc 2 "--count" "$M" --out "$OUT/s" --count abc
case_ synth_max_disparity_nan 2 "max_disparity" "$M" --out "$OUT/s" --count 1 --max-disparity nan

echo "fuzz corpus: $passed passed, $failed failed"
[ "$failed" -eq 0 ] || { echo "failed: ${failures[*]}"; exit 1; }
