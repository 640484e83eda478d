// evaluate: error table (paper Table 1), uncertainty quality and plots of one or more models
// against an SGBM baseline computed in the same run, on a dataset with ground truth.
#include <algorithm>
#include <iostream>
#include <limits>
#include <sstream>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/domain_shift.hpp"
#include "bayes_stereo/lab/evaluation.hpp"
#include "bayes_stereo/lab/report.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"

using namespace bayes_stereo::core;
namespace fs = std::filesystem;

namespace {
void usage() {
  std::cout
      << "evaluate --dataset KIND --root DIR --model M [--model M2 ...] --out DIR\n"
         "         [--samples 8] [--scale S] [--max-disparity D] [--seed 0] [--limit N]\n"
         "         [--panels 4] [--panel-width 900] [--steps 100] [--workers W] "
         "[--threads-per-worker N]\n"
         "         [--memory-budget-gb 8] [--hints sgbm|none (guided models; default sgbm)]\n"
         "         [--convergence] [--convergence-samples 1,2,4,8,16] [--convergence-repeats 3]\n"
         "         [--shifts noise,blur,invert,flip,grey|all] [--noise-sigma 20] [--blur-sigma 2]\n"
         "         [--sampling independent|antithetic (MC draws; default independent)]\n"
         "         [--uncertainty-mode mc|propagation] [--fidelity] [--fidelity-samples 8,16,64]\n"
         "         [--propagation-correlation L (head levels; default: each checkpoint's)]\n"
         "         [--propagation-variance-scale K (default: each checkpoint's)]\n"
         "         [--propagation-method channel_mean_field|full (propagation mode; full: every\n"
         "          channel's variance, for the fidelity comparison; default channel_mean_field)]\n"
         "         [--weight-cache-mib N (MC's cache of drawn weights; 0 = off; default 16)]\n"
         "         [--bf16-3d (3D convs in bfloat16: faster, ~0.07 px from float)]\n"
         "         [--max-input-pixels N (the node's pixel budget; 0 = none)]\n"
         "         [--upsampling bilinear|joint_bilateral] [--jbu-sigma-colour 12] "
         "[--jbu-sigma-space 1]\n"
         "         [--softargmin-window K (head levels; default: each checkpoint's)]\n"
         "  KIND: middlebury2014 middlebury2001 kitti2012 kitti2015 sceneflow synthetic\n"
         "  M: a checkpoint (*.pt) or random:<variant>:<preset> (untrained weights)\n"
         "  S: input scale before the network and SGBM (default per dataset: 1.0 for\n"
         "     middlebury2001 and synthetic, 0.5 for the others; 1.0 with --max-input-pixels)\n"
         "  --max-input-pixels N: each pair is scaled for the network as the node scales it\n"
         "     (min(S, sqrt(N / pixels))), its outputs upsampled to the pair's own size as the\n"
         "     node does (--upsampling) and scored against the GT at that size; SGBM runs at the\n"
         "     pair's full size (S). "
      << kDefaultMaxInputPixels
      << " is the node's default\n"
         "  D: evaluate only GT < D px (default: the smallest model range / S)\n"
         "  --shifts: also evaluate every pair under these controlled domain shifts (noise: "
         "Gaussian,\n"
         "     --noise-sigma grey levels; blur: Gaussian, --blur-sigma px; invert: 255 - v; flip: "
         "views\n"
         "     swapped and mirrored, GT warped to the other view; grey: both views in grey, as a\n"
         "     mono image_rect reaches the node)\n"
         "  writes table.md, table.csv, summary.json, hist_*.png, sparsification_*.png,\n"
         "  reliability_*.png, panel_*.png (first --panels pairs) and, with --convergence,\n"
         "  convergence_*.png\n"
         "  --fidelity: also runs each model in propagation mode and in MC mode with each T of\n"
         "     --fidelity-samples (independent seeds), and tabulates the pixel-wise Pearson\n"
         "     correlation of their epistemic sigma with the largest T and their sparsification "
         "AUC\n";
}

std::vector<DomainShift> parseShifts(const std::string& text) {
  std::vector<DomainShift> out;
  if (text.empty()) return out;
  if (text == "all") return allShifts();
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) {
    const DomainShift s = parseShift(item);
    if (s == DomainShift::kNone) continue;  // the clean pass always runs
    if (std::find(out.begin(), out.end(), s) == out.end()) out.push_back(s);
  }
  return out;
}

// Every flag but --max-disparity (its default needs the models), in the order the tool has always
// read them, so the first bad flag is still the one reported; proves --out writable.
EvaluationOptions parseConfig(const CliArgs& a) {
  EvaluationOptions c;
  c.kind = a.str("--dataset");
  c.root = a.str("--root");
  c.out_dir = a.str("--out");
  c.specs = a.all("--model");
  if (c.specs.empty()) throw ConfigError("--model is required (one or more)");
  c.so = readSamplerFlags(a);
  SamplerOptions& so = c.so;
  c.output = OutputFlags::read(a);
  c.output.applyTo(so);
  so.input_scale =
      a.real("--scale", so.max_input_pixels > 0 ? 1.0 : defaultInputScale(c.kind), 0.05, 1.0);
  so.uncertainty_mode = parseUncertaintyMode(a.str("--uncertainty-mode", "mc"));
  so.antithetic = parseSampling(a.str("--sampling", samplingName(so.antithetic)));
  c.fidelity = a.has("--fidelity");
  c.fid_t = a.integers("--fidelity-samples", {8, 16, 64}, 2, 1000);
  std::sort(c.fid_t.begin(), c.fid_t.end());
  so.validate();
  c.limit = a.integer("--limit", 0, 0, 100'000'000);  // 0 = all pairs
  c.panels = a.integer("--panels", 4, 0, 1000);
  c.steps = static_cast<int>(a.integer("--steps", 100, 1, 10000));
  c.panel_width = static_cast<int>(a.integer("--panel-width", 900, 200, 8000));
  c.budget = a.real("--memory-budget-gb", 8.0, 0.1, 1e4) * 1e9;
  c.convergence = a.has("--convergence");
  c.conv_t = a.integers("--convergence-samples", {1, 2, 4, 8, 16}, 1, 1000);
  c.conv_repeats = static_cast<int>(a.integer("--convergence-repeats", 3, 2, 100));
  ensureWritableDir("--out", c.out_dir);  // before the work, not after it

  c.shifts = parseShifts(a.str("--shifts", ""));
  c.shift_opt.noise_sigma = a.real("--noise-sigma", c.shift_opt.noise_sigma);
  c.shift_opt.blur_sigma = a.real("--blur-sigma", c.shift_opt.blur_sigma);
  c.shift_opt.seed = so.seed;
  c.shift_opt.validate();

  c.hint_source = parseHintSource(a.str("--hints", "sgbm"));
  c.bf16_3d = a.has("--bf16-3d");
  c.propagation = PropagationFlags::read(a);
  c.inference = InferenceFlags::read(a);
  c.validate();
  return c;
}
}  // namespace

int main(int argc, char** argv) {
  return runToolMain("evaluate", argc, argv, usage, [&]() -> int {
    CliArgs a(argc, argv,
              unite({"--dataset",
                     "--root",
                     "--model",
                     "--samples",
                     "--scale",
                     "--max-disparity",
                     "--out",
                     "--seed",
                     "--limit",
                     "--panels",
                     "--panel-width",
                     "--steps",
                     "--workers",
                     "--threads-per-worker",
                     "--convergence-samples",
                     "--convergence-repeats",
                     "--memory-budget-gb",
                     "--shifts",
                     "--noise-sigma",
                     "--blur-sigma",
                     "--hints",
                     "--uncertainty-mode",
                     "--sampling",
                     "--fidelity-samples",
                     "--propagation-correlation",
                     "--propagation-variance-scale"},
                    unite(OutputFlags::names(), InferenceFlags::names())),
              {"--convergence", "--fidelity", "--bf16-3d"});
    const EvaluationOptions c = parseConfig(a);
    if (const auto w = requestBf16Conv3d(c.bf16_3d); !w.empty())
      std::cerr << "evaluate: warning: " << w << "\n";
    const auto dataset = openDataset(c.kind, c.root);
    EvaluationResults r;
    configureCpuRuntime();
    r.runs = loadModels(c);
    const int min_range = minRange(r.runs);
    r.max_disparity = a.real("--max-disparity", min_range / c.so.input_scale, 1e-3, 1e5);
    r.sgbm = evaluationSgbm(min_range, c.so.input_scale);

    fs::create_directories(c.out_dir);
    const fs::path out(c.out_dir);
    r.totals = evaluatePairs(*dataset, c, r.max_disparity, r.sgbm, r.runs, out);
    checkEvaluatedPixels(c, r.totals, r.max_disparity);
    if (c.convergence && r.totals.n > 0) r.convergence = evaluateConvergence(r.runs, c, r.totals);
    writeReport(makeReport(c, r, out), out);
    std::cout << summaryLine(c, r) << "\n";
    return 0;
  });
}
