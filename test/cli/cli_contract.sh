#!/usr/bin/env bash
# The command-line contract, the same for every tool (all parse with CliArgs and run through
# runToolMain): --help prints the usage on stdout and exits 0; an unknown flag and a malformed
# number each exit 2 with exactly one line on stderr, naming the flag. Each case runs under a timeout, stdin
# /dev/null. The ROS tools (bag_pairs, demo_report, make_bag) need the ROS
# environment: source devel/setup.bash first.
#
# cli_contract.sh BIN_DIR   (BIN_DIR holds the tools; a missing tool is a failure)
# Prints one line per case and "cli contract: N passed, M failed"; exits 1 on any failure.
set -uo pipefail
BIN="${1:?usage: cli_contract.sh BIN_DIR}"
TIMEOUT="${BAYES_CLI_TIMEOUT:-60}"  # s per case
export OPENBLAS_NUM_THREADS=1
C="$(mktemp -d /tmp/bayes_cli.XXXXXX)"
trap 'rm -rf "$C"' EXIT
passed=0
failed=0
failures=()

# case_ NAME help TOOL ARGS...: exit 0 and a non-empty stdout.
# case_ NAME error NEEDLE TOOL ARGS...: exit 2 and exactly one stderr line, holding NEEDLE.
case_() {
  local name="$1" kind="$2" needle=""
  shift 2
  if [ "$kind" = error ]; then
    needle="$1"
    shift
  fi
  local t0=$SECONDS rc lines ok=1 why=""
  timeout -k 5 "$TIMEOUT" "$@" >"$C/stdout" 2>"$C/stderr" </dev/null
  rc=$?
  lines=$(grep -c '' "$C/stderr")
  if [ "$kind" = help ]; then
    if [ "$rc" -ne 0 ]; then ok=0; why="exit $rc, expected 0"; fi
    if [ ! -s "$C/stdout" ]; then ok=0; why="$why; empty stdout"; fi
  else
    if [ "$rc" -ne 2 ]; then ok=0; why="exit $rc, expected 2"; fi
    if [ "$lines" -ne 1 ]; then ok=0; why="$why; $lines stderr lines, expected 1"; fi
    if ! grep -qF -- "$needle" "$C/stderr"; then ok=0; why="$why; stderr lacks '$needle'"; fi
  fi
  if [ "$ok" -eq 1 ]; then
    passed=$((passed + 1))
    if [ "$kind" = help ]; then
      echo "ok   $name (exit $rc, $((SECONDS - t0)) s): $(grep -c '' "$C/stdout") usage lines"
    else
      echo "ok   $name (exit $rc, $((SECONDS - t0)) s): $(head -c 200 "$C/stderr" | head -1)"
    fi
  else
    failed=$((failed + 1))
    failures+=("$name")
    echo "FAIL $name: ${why#; }"
    head -c 2000 "$C/stderr" | sed 's/^/     | /'
  fi
}

# contract TOOL NUMERIC_FLAG ARGS...: the three cases for one tool. ARGS are the tool's required
# flags (never opened: the numbers are parsed first), then NUMERIC_FLAG abc is appended.
found=0
contract() {
  local tool="$1" flag="$2"
  shift 2
  if [ ! -x "$BIN/$tool" ]; then
    failed=$((failed + 1))
    failures+=("$tool")
    echo "FAIL $tool: not in $BIN"
    return 0
  fi
  found=$((found + 1))
  case_ "${tool}_help" help "$BIN/$tool" --help
  case_ "${tool}_unknown_flag" error bogus "$BIN/$tool" --bogus-flag
  # A tool without a numeric flag (NUMERIC_FLAG "-") gets its required-flag case instead.
  if [ "$flag" = - ]; then
    case_ "${tool}_no_args" error "--" "$BIN/$tool"
  else
    case_ "${tool}_${flag#--}_abc" error "$flag" "$BIN/$tool" "$@" "$flag" abc
  fi
}

X="$C/no_such"  # paths the tools must not reach before rejecting the number
contract adapt --steps --model "$X.pt" --out "$C/adapt"
contract average_weights - --model "$X.pt" --out "$C/avg.pt"
contract bag_pairs --every --bag "$X.bag" --out "$C/pairs"
contract bench_core --frames
contract benchmark --repeats
contract calibrate --count --model "$X.pt" --out "$C/calib.json"
contract demo_report --panels --input "$X.bag" --recorded "$X.rec.bag" --out "$C/report"
contract evaluate --samples --dataset middlebury2014 --root "$X" --out "$C/eval" --model "$X.pt"
contract infer --samples --left "$X.png" --right "$X.png" --model "$X.pt" --out "$C/infer"
contract make_bag --synthetic --out "$C/out.bag"
contract make_synthetic --count --out "$C/synth"
contract train --steps --variant probabilistic --preset tiny --out "$C/train"

# More malformed values, each rejected before any work with exit 2 and one line naming its flag:
# sizes (WxH), ranges (MIN,MAX) and inputs the ROS tools check before opening a bag.
T=(--variant probabilistic --preset tiny --out "$C/train")
A=(--model "$X.pt" --out "$C/adapt")
case_ train_crop_abc error "--crop abc" "$BIN/train" "${T[@]}" --crop abc
case_ train_crop_10x10 error "--crop 10x10" "$BIN/train" "${T[@]}" --crop 10x10
case_ train_crop_trailing_x error "--crop 256x128x" "$BIN/train" "${T[@]}" --crop 256x128x
case_ train_threads_0 error "--threads 0" "$BIN/train" "${T[@]}" --threads 0
case_ train_world_size_0 error "--world-size 0" "$BIN/train" "${T[@]}" --world-size 0
case_ train_rank_outside error "--rank 2" "$BIN/train" "${T[@]}" --world-size 2 --rank 2
case_ train_master_no_port error "--master host" "$BIN/train" "${T[@]}" --world-size 2 --master host
case_ train_dist_timeout_0 error "--dist-timeout 0" "$BIN/train" "${T[@]}" --dist-timeout 0
case_ train_batch_0 error "--batch 0" "$BIN/train" "${T[@]}" --batch 0
I=(--left "$X.png" --right "$X.png" --model "$X.pt" --out "$C/infer")
case_ infer_weight_cache_mib_huge error "--weight-cache-mib 4096" "$BIN/infer" "${I[@]}" \
  --weight-cache-mib 4096
case_ infer_propagation_method_bogus error "--propagation-method bogus" "$BIN/infer" "${I[@]}" \
  --propagation-method bogus
case_ adapt_crop_abc error "--crop abc" "$BIN/adapt" "${A[@]}" --crop abc
case_ adapt_crop_no_height error "--crop 256x" "$BIN/adapt" "${A[@]}" --crop 256x
case_ adapt_crop_huge error "--crop 99999999999x128" "$BIN/adapt" "${A[@]}" --crop 99999999999x128
case_ adapt_scale_range_abc error "--scale-range" "$BIN/adapt" "${A[@]}" --scale-range abc,1
case_ adapt_scale_range_one_value error "expected MIN,MAX" "$BIN/adapt" "${A[@]}" --scale-range 0.5
case_ adapt_scale_range_nan error "--scale-range" "$BIN/adapt" "${A[@]}" --scale-range nan,1
case_ adapt_euroc_every_0 error "--euroc-every 0" "$BIN/adapt" "${A[@]}" --euroc-every 0
# --workers 0 once divided the cores by zero in calibrate (SIGFPE) before any check.
case_ calibrate_workers_0 error "--workers 0" "$BIN/calibrate" --model "$X.pt" --out "$C/c.json" --workers 0
case_ calibrate_seed_negative error "--seed -1" "$BIN/calibrate" --model "$X.pt" --out "$C/c.json" --seed -1
case_ adapt_batch_0 error "--batch 0" "$BIN/adapt" "${A[@]}" --batch 0
case_ adapt_world_size_0 error "--world-size 0" "$BIN/adapt" "${A[@]}" --world-size 0
case_ adapt_rank_outside error "--rank 2" "$BIN/adapt" "${A[@]}" --world-size 2 --rank 2
case_ adapt_master_no_port error "--master host" "$BIN/adapt" "${A[@]}" --world-size 2 --master host
case_ bench_core_size_abc error "--size abc" "$BIN/bench_core" --size abc
case_ make_bag_size_abc error "--size abc" "$BIN/make_bag" --out "$C/out.bag" --synthetic 1 --size abc
case_ make_bag_rate_abc error "--rate" "$BIN/make_bag" --out "$C/out.bag" --synthetic 1 --rate abc
case_ make_bag_out_unwritable error "--out" "$BIN/make_bag" --out /dev/null/x.bag --synthetic 1
case_ bag_pairs_bag_missing error "--bag" "$BIN/bag_pairs" --bag "$X.bag" --out "$C/pairs"
case_ bag_pairs_left_alone error "--left" "$BIN/bag_pairs" --bag "$X.bag" --out "$C/pairs" --left /l
case_ adapt_bag_missing error "--bag '$X.bag'" "$BIN/adapt" "${A[@]}" --bag "$X.bag"
case_ adapt_bag_every_0 error "--bag-every 0" "$BIN/adapt" "${A[@]}" --bag "$X.bag" --bag-every 0
case_ demo_report_input_missing error "--input" "$BIN/demo_report" --input "$X.bag" \
  --recorded "$X.rec.bag" --out "$C/report"

if [ "$found" -eq 0 ]; then
  echo "cli contract: no tool found in $BIN"
  exit 1
fi
echo "cli contract: $passed passed, $failed failed"
[ "$failed" -eq 0 ] || { echo "failed: ${failures[*]}"; exit 1; }
