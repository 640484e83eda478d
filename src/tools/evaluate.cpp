// evaluate: error table (paper Table 1), uncertainty quality and plots of one or more models
// against an SGBM baseline computed in the same run, on a dataset with ground truth.
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>
#include <sstream>
#include <thread>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/colormap.hpp"
#include "bayes_stereo/lab/dataset.hpp"
#include "bayes_stereo/lab/domain_shift.hpp"
#include "bayes_stereo/lab/grid_measure.hpp"
#include "bayes_stereo/lab/metrics.hpp"
#include "bayes_stereo/lab/plots.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/memory_budget.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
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
         "     pair's full size (S). 76800 is the node's default\n"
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

double defaultScale(const std::string& kind) {
  return kind == "middlebury2001" || kind == "synthetic" ? 1.0 : 0.5;
}

std::string fileSafe(std::string s) {
  for (char& c : s)
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_' && c != '.') c = '_';
  return s;
}

std::string modelLabel(const std::string& spec) {
  if (spec.rfind("random:", 0) == 0) return fileSafe(spec);
  const fs::path p(spec);
  std::string stem = p.stem().string();
  if (stem == "checkpoint" && p.has_parent_path()) stem = p.parent_path().filename().string();
  return fileSafe(stem);
}

std::string f2(double v, int digits = 2) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.*f", digits, v);
  return buf;
}

// PNG at the strongest compression: the plots go into the repository (docs/results).
void writePng(const fs::path& path, const cv::Mat& img) {
  if (!cv::imwrite(path.string(), img, {cv::IMWRITE_PNG_COMPRESSION, 9}))
    throw InputError("cannot write '" + path.string() + "'");
}

cv::Mat sqrtOf(const cv::Mat& v) {
  cv::Mat s;
  cv::sqrt(cv::max(v, 0.0), s);
  return s;
}

// One row of the --fidelity table: a mode (propagation or MC with T samples) of one model.
struct FidelityRow {
  std::string name;
  std::unique_ptr<StereoEstimator> estimator;
  ErrorAccumulator acc;
  double ms_sum = 0.0;
  // Pooled sums for the Pearson correlation of epistemic sigma with the reference row.
  double n = 0, sx = 0, sy = 0, sxx = 0, syy = 0, sxy = 0;
  double pearson() const {
    const double cov = sxy - sx * sy / n, vx = sxx - sx * sx / n, vy = syy - sy * sy / n;
    return vx > 0 && vy > 0 ? cov / std::sqrt(vx * vy) : 0.0;
  }
};

struct ModelRun {
  std::vector<FidelityRow> fidelity;  // with --fidelity: propagation, then MC by increasing T
  std::string spec, label;
  std::shared_ptr<StereoModel> model;
  std::unique_ptr<StereoEstimator> estimator;
  ErrorAccumulator acc;
  std::vector<ErrorAccumulator> shift_acc;  // one per --shifts entry
  GridAccumulator grid_d, grid_a, grid_e;   // disparity, aleatoric and epistemic sigma
  double ms_sum = 0.0;
  double scale_sum = 0.0;  // the pairs' network scales (budgetScale), summed
  int pairs = 0;
  int samples_run = 0;
};

double percentile(std::vector<float> v, double p) {
  if (v.empty()) return 0.0;
  const size_t k = std::min(v.size() - 1, static_cast<size_t>(p / 100.0 * v.size()));
  std::nth_element(v.begin(), v.begin() + k, v.end());
  return v[k];
}

nlohmann::json statsJson(const ErrorStats& s, double ms) {
  return {{"pixels", s.pixels},
          {"density", s.density()},
          {"bad1_percent", s.bad1},
          {"bad3_percent", s.bad3},
          {"bad5_percent", s.bad5},
          {"mae_px", s.mae},
          {"rmse_px", s.rmse},
          {"mean_sigma_aleatoric_px", s.mean_sigma_aleatoric},
          {"mean_sigma_epistemic_px", s.mean_sigma_epistemic},
          {"ms_per_pair", ms}};
}

std::string mdRow(const std::string& name, const ErrorStats& s, double ms, bool sigmas) {
  std::ostringstream o;
  o << "| " << name << " | " << f2(s.bad1) << " | " << f2(s.bad3) << " | " << f2(s.bad5) << " | "
    << f2(s.mae) << " | " << f2(s.rmse) << " | "
    << (sigmas ? f2(s.mean_sigma_aleatoric) : std::string("-")) << " | "
    << (sigmas ? f2(s.mean_sigma_epistemic) : std::string("-")) << " | "
    << f2(100.0 * s.density(), 1) << " | " << f2(ms, 0) << " |\n";
  return o.str();
}

std::string csvRow(const std::string& name, const std::string& kind, const ErrorStats& s, double ms,
                   const std::string& uncertainty, const std::string& grid) {
  std::ostringstream o;
  o << name << "," << kind << "," << s.bad1 << "," << s.bad3 << "," << s.bad5 << "," << s.mae << ","
    << s.rmse << "," << s.mean_sigma_aleatoric << "," << s.mean_sigma_epistemic << ","
    << s.density() << "," << ms << "," << uncertainty << "," << grid << "\n";
  return o.str();
}

std::string calibrationRow(const std::string& model, const std::string& sigma, double scale,
                           const CalibrationStats& c) {
  std::ostringstream o;
  o << "| " << model << " | " << sigma << " | " << f2(scale, 3) << " | " << f2(100 * c.coverage1, 1)
    << " | " << f2(100 * c.coverage2, 1) << " | " << f2(c.nll, 3) << " | "
    << f2(100 * c.mean_abs_coverage_error, 1) << " |\n";
  return o.str();
}

// Mask of the pixels evaluated for a pair: GT, non-occluded where the set says, inside the range.
cv::Mat evaluationMask(const DatasetSample& s, double max_disp) {
  cv::Mat mask = s.valid.clone();
  if (!s.nonoccluded.empty()) mask &= s.nonoccluded;
  mask &= (s.disparity > 0.0f) & (s.disparity < static_cast<float>(max_disp));
  return mask;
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

// Std (px) over `repeats` estimates of one pair with T samples each, mean over GT pixels, for the
// disparity and the combined sigma (the paper's Fig. 5).
std::pair<double, double> repeatStd(const std::shared_ptr<StereoModel>& model, SamplerOptions so,
                                    int t, int repeats, const DatasetSample& s,
                                    const cv::Mat& mask) {
  so.num_samples = t;
  cv::Mat sum_d, sq_d, sum_s, sq_s;
  for (int r = 0; r < repeats; ++r) {
    so.seed = 1000003ULL * (r + 1) + static_cast<std::uint64_t>(t);
    StereoEstimator est(model, so);
    const StereoEstimate e = est.estimate(s.left, s.right);
    cv::Mat d, sg;
    e.disparity.convertTo(d, CV_64F);
    sqrtOf(e.variance).convertTo(sg, CV_64F);
    if (r == 0) {
      sum_d = d.clone(), sq_d = d.mul(d), sum_s = sg.clone(), sq_s = sg.mul(sg);
    } else {
      sum_d += d, sq_d += d.mul(d), sum_s += sg, sq_s += sg.mul(sg);
    }
  }
  auto meanStd = [&](const cv::Mat& sum, const cv::Mat& sq) {
    cv::Mat var = sq / repeats - (sum / repeats).mul(sum / repeats);
    var = cv::max(var * (repeats / std::max(1.0, repeats - 1.0)), 0.0);  // unbiased
    cv::Mat sd;
    cv::sqrt(var, sd);
    return cv::mean(sd, mask)[0];
  };
  return {meanStd(sum_d, sq_d), meanStd(sum_s, sq_s)};
}

/// Settings of one run, read from the command line (px unless named otherwise).
struct EvalConfig {
  std::string kind, root, out_dir;
  std::vector<std::string> specs;  ///< --model, one or more
  SamplerOptions so;
  bool fidelity = false;
  std::vector<int> fid_t;  ///< --fidelity-samples (T), increasing
  long long limit = 0;     ///< pairs; 0 = all pairs
  long long panels = 4;    ///< panel_*.png for this many first pairs
  int steps = 100;         ///< sparsification steps
  int panel_width = 900;   ///< px
  double budget = 8e9;     ///< memory budget (bytes)
  bool convergence = false;
  std::vector<int> conv_t;  ///< --convergence-samples (T)
  int conv_repeats = 3;
  std::vector<DomainShift> shifts;  ///< without kNone: the clean pass always runs
  DomainShiftOptions shift_opt;
  HintSource hint_source = HintSource::kSgbm;
  bool bf16_3d = false;          ///< --bf16-3d: 3D convs in bfloat16 (setBf16Conv3dEnabled)
  OutputFlags output;            ///< --max-input-pixels, --upsampling, --softargmin-window, ...
  PropagationFlags propagation;  ///< --propagation-correlation, --propagation-variance-scale
};

// Every flag but --max-disparity (its default needs the models), in the order the tool has always
// read them, so the first bad flag is still the one reported; proves --out writable.
EvalConfig parseConfig(const CliArgs& a) {
  EvalConfig c;
  c.kind = a.str("--dataset");
  c.root = a.str("--root");
  c.out_dir = a.str("--out");
  c.specs = a.all("--model");
  if (c.specs.empty()) throw ConfigError("--model is required (one or more)");
  const int cores = std::max(1u, std::thread::hardware_concurrency());
  // Every flag is bounded before any arithmetic on it (--workers 0 once divided by zero).
  SamplerOptions& so = c.so;
  so.num_samples = static_cast<int>(a.integer("--samples", 8, 1, 10000));
  so.seed =
      static_cast<std::uint64_t>(a.integer("--seed", 0, 0, std::numeric_limits<long long>::max()));
  so.num_workers = static_cast<int>(a.integer("--workers", std::min(2, cores), 1, 64));
  so.threads_per_worker = static_cast<int>(
      a.integer("--threads-per-worker", std::max(1, cores / so.num_workers), 1, 64));
  c.output = OutputFlags::read(a);
  c.output.applyTo(so);
  so.input_scale =
      a.real("--scale", so.max_input_pixels > 0 ? 1.0 : defaultScale(c.kind), 0.05, 1.0);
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
  return c;
}

// The --fidelity rows of a stochastic model: propagation, then MC with each T of `fid_t`.
void addFidelityRows(ModelRun& r, const SamplerOptions& so, const std::vector<int>& fid_t) {
  auto add_row = [&](const std::string& name, const SamplerOptions& fo) {
    FidelityRow row;
    row.name = name;
    row.estimator = std::make_unique<StereoEstimator>(r.model, fo);
    r.fidelity.push_back(std::move(row));
  };
  SamplerOptions fo = so;
  fo.uncertainty_mode = UncertaintyMode::kPropagation;
  add_row("propagation", fo);
  fo.uncertainty_mode = UncertaintyMode::kMonteCarlo;
  for (int t : fid_t) {
    fo.num_samples = t;
    fo.seed = so.seed + 1000 + static_cast<std::uint64_t>(t);  // independent of each other
    add_row("MC T=" + std::to_string(t), fo);
  }
}

// Loads every --model with its estimator (labels made unique) and its --fidelity rows.
std::vector<ModelRun> loadModels(const EvalConfig& c) {
  std::vector<ModelRun> runs;
  for (const auto& spec : c.specs) {
    ModelRun r;
    r.spec = spec;
    configureCpuRuntime();
    r.model = StereoModel::load(spec);
    r.model->setHintSource(c.hint_source);
    c.propagation.applyTo(*r.model);
    c.output.applyTo(*r.model);
    r.label = modelLabel(spec);
    for (const auto& o : runs)
      if (o.label == r.label) r.label += "_" + std::to_string(runs.size());
    r.estimator = std::make_unique<StereoEstimator>(r.model, c.so);
    r.shift_acc.resize(c.shifts.size());
    if (c.fidelity && r.model->stochastic()) addFidelityRows(r, c.so, c.fid_t);
    runs.push_back(std::move(r));
  }
  return runs;
}

// The smallest disparity range (px) of the models.
int minRange(const std::vector<ModelRun>& runs) {
  int min_range = 1 << 30;
  for (const auto& r : runs) min_range = std::min(min_range, r.model->options().max_disparity);
  return min_range;
}

/// Totals of the pass over the pairs (pixel counts at the input resolution, times in ms).
struct PassTotals {
  size_t n = 0;  ///< pairs evaluated
  ErrorAccumulator sgbm_dense, sgbm_valid;
  ErrorAccumulator padded_dense, padded_valid;  ///< SGBM with the hints' left padding (context)
  double sgbm_ms = 0.0;                         ///< SGBM, summed over the pairs
  GridAccumulator sgbm_grid;                    ///< SGBM's dense disparity
  int masked_pairs = 0;                         ///< pairs with an occlusion mask
  long long gt_pixels = 0, range_pixels = 0;    ///< valid GT pixels; those also in the range
  std::vector<std::string> panel_files;
  DatasetSample conv_sample;  ///< the first pair, for --convergence
  cv::Mat conv_mask;
};

// The evaluation mask of a pair (as evaluationMask()), counting its GT pixels into `p`.
cv::Mat countedMask(const DatasetSample& s, double max_disp, PassTotals& p) {
  cv::Mat mask = s.valid.clone();
  if (!s.nonoccluded.empty()) {
    mask &= s.nonoccluded;
    ++p.masked_pairs;
  }
  p.gt_pixels += cv::countNonZero(mask);
  mask &= (s.disparity > 0.0f) & (s.disparity < static_cast<float>(max_disp));
  p.range_pixels += cv::countNonZero(mask);
  return mask;
}

// The grid ratios of `map` into `acc` where it is large enough to measure.
void addGrid(GridAccumulator& acc, const cv::Mat& map, double scale = 1.0) {
  if (map.rows >= 32 && map.cols >= 32) acc.add(gridRatios(map, scale));
}

// One model on one pair: its errors, its time and, with `panel`, its panel_*.png.
void evaluateModel(ModelRun& r, const DatasetSample& s, const cv::Mat& mask, bool panel,
                   int panel_width, const fs::path& out, std::vector<std::string>& panel_files) {
  const StereoEstimate e = r.estimator->estimate(s.left, s.right);
  r.acc.add(e.disparity, s.disparity, mask, cv::Mat(), e.aleatoric_variance, e.epistemic_variance);
  addGrid(r.grid_d, e.disparity, e.scale);
  addGrid(r.grid_a, sqrtOf(e.aleatoric_variance), e.scale);
  if (r.model->stochastic()) addGrid(r.grid_e, sqrtOf(e.epistemic_variance), e.scale);
  r.ms_sum += e.total_ms;
  r.scale_sum += e.scale;
  r.samples_run = e.samples;
  ++r.pairs;
  if (panel) {
    cv::Mat err;
    cv::absdiff(e.disparity, s.disparity, err);
    const std::string file = "panel_" + r.label + "_" + fileSafe(s.name) + ".png";
    writePng(out / file,
             qualitativePanel(s.left, err, mask, sqrtOf(e.aleatoric_variance), sqrtOf(e.variance),
                              r.label + " on " + s.name, panel_width));
    panel_files.push_back(file);
  }
}

// The --fidelity rows of one model on one pair: their errors, times and the pooled sums of the
// Pearson correlation of their epistemic sigma with the last row's.
void evaluateFidelity(ModelRun& r, const DatasetSample& s, const cv::Mat& mask) {
  if (r.fidelity.empty()) return;
  std::vector<cv::Mat> sigma;
  for (auto& f : r.fidelity) {
    const StereoEstimate e = f.estimator->estimate(s.left, s.right);
    f.acc.add(e.disparity, s.disparity, mask, cv::Mat(), e.aleatoric_variance,
              e.epistemic_variance);
    f.ms_sum += e.total_ms;
    sigma.push_back(sqrtOf(e.epistemic_variance));
  }
  const cv::Mat& ref = sigma.back();  // MC with the largest T
  for (size_t k = 0; k < r.fidelity.size(); ++k) {
    auto& f = r.fidelity[k];
    for (int y = 0; y < mask.rows; ++y) {
      const auto* m = mask.ptr<std::uint8_t>(y);
      const auto* px = sigma[k].ptr<float>(y);
      const auto* py = ref.ptr<float>(y);
      for (int x = 0; x < mask.cols; ++x) {
        if (!m[x]) continue;
        const double a = px[x], b = py[x];
        f.n += 1, f.sx += a, f.sy += b, f.sxx += a * a, f.syy += b * b, f.sxy += a * b;
      }
    }
  }
}

// Every model on pair `i` under each --shifts entry.
void evaluateShifts(std::vector<ModelRun>& runs, const DatasetSample& s, size_t i,
                    const EvalConfig& c, double max_disp) {
  for (size_t k = 0; k < c.shifts.size(); ++k) {
    const DatasetSample t = applyShift(s, c.shifts[k], c.shift_opt, i);
    const cv::Mat tmask = evaluationMask(t, max_disp);
    for (auto& r : runs) {
      const StereoEstimate e = r.estimator->estimate(t.left, t.right);
      r.shift_acc[k].add(e.disparity, t.disparity, tmask, cv::Mat(), e.aleatoric_variance,
                         e.epistemic_variance);
    }
  }
}

// The pass over the pairs: SGBM and every model (with its fidelity rows and shifts) on each.
PassTotals evaluatePairs(const Dataset& dataset, const EvalConfig& c, double max_disp,
                         const SgbmOptions& sgbm_opt, std::vector<ModelRun>& runs,
                         const fs::path& out) {
  PassTotals p;
  p.n = c.limit > 0 ? std::min<size_t>(dataset.size(), c.limit) : dataset.size();
  for (size_t i = 0; i < p.n; ++i) {
    DatasetSample s = dataset.load(i);
    const double scale =
        budgetScale(s.left.cols, s.left.rows, c.so.input_scale, c.so.max_input_pixels);
    for (const auto& r : runs)
      checkInputSize(r.model->options(), s.left.size(), scale, c.so.num_workers, c.budget,
                     "pair '" + s.name + "'");
    const cv::Mat mask = countedMask(s, max_disp, p);
    const SgbmResult sg = runSgbm(s.left, s.right, sgbm_opt);
    p.sgbm_ms += sg.ms;
    const cv::Mat sgbm_filled = fillFromLeft(sg.disparity, sg.valid);
    p.sgbm_dense.add(sgbm_filled, s.disparity, mask);
    addGrid(p.sgbm_grid, sgbm_filled);
    p.sgbm_valid.add(sg.disparity, s.disparity, mask, sg.valid);
    SgbmOptions padded_opt = sgbm_opt;
    padded_opt.pad_left = true;
    const SgbmResult pg = runSgbm(s.left, s.right, padded_opt);
    p.padded_dense.add(fillFromLeft(pg.disparity, pg.valid), s.disparity, mask);
    p.padded_valid.add(pg.disparity, s.disparity, mask, pg.valid);
    for (auto& r : runs)
      evaluateModel(r, s, mask, static_cast<long long>(i) < c.panels, c.panel_width, out,
                    p.panel_files);
    for (auto& r : runs) evaluateFidelity(r, s, mask);
    evaluateShifts(runs, s, i, c, max_disp);
    if (i == 0) p.conv_sample = s, p.conv_mask = mask;
    std::cerr << "evaluate: " << (i + 1) << "/" << p.n << " " << s.name << "\n";
  }
  return p;
}

/// The outputs under construction: table.md (with its later sections apart), table.csv and
/// summary.json.
struct Report {
  std::ostringstream md, csv, unc, cal, shift_md, grid;
  std::vector<std::string> notes;
  nlohmann::json j;
};

std::string maskText(int masked_pairs, size_t n) {
  if (masked_pairs == static_cast<int>(n))
    return "non-occluded GT pixels (every pair has an occlusion mask)";
  if (masked_pairs == 0) return "all GT pixels (the set has no occlusion mask)";
  return "non-occluded GT pixels for the " + std::to_string(masked_pairs) + " of " +
         std::to_string(n) + " pairs with an occlusion mask, all GT pixels elsewhere";
}

// summary.json before the per-model entries.
nlohmann::json summaryJson(const EvalConfig& c, const PassTotals& p, double max_disp,
                           const SgbmOptions& sgbm_opt, const std::string& mask_text,
                           const ErrorStats& sd, const ErrorStats& sv) {
  nlohmann::json j;
  j["dataset"] = c.kind;
  j["root"] = c.root;
  j["pairs"] = p.n;
  j["scale"] = c.so.input_scale;
  j["max_input_pixels"] = c.so.max_input_pixels;
  j["upsampling"] = upsampleMethodName(c.so.upsampling);
  j["sgbm_scale"] = c.so.input_scale;  // SGBM runs at --scale, never at the budget
  j["max_disparity_px"] = max_disp;
  j["samples"] = c.so.num_samples;
  j["uncertainty_mode"] = uncertaintyModeName(c.so.uncertainty_mode);
  j["bf16_3d"] = c.bf16_3d;
  j["seed"] = c.so.seed;
  j["sampling"] = samplingName(c.so.antithetic);
  j["mask"] = mask_text;
  j["predictive_distribution"] = "laplace (variance sigma^2, scale sigma / sqrt 2)";
  j["shifts"] = nlohmann::json::array();
  for (DomainShift sh : c.shifts) j["shifts"].push_back(shiftName(sh));
  j["shift_options"] = {{"noise_sigma", c.shift_opt.noise_sigma},
                        {"blur_sigma_px", c.shift_opt.blur_sigma}};
  j["gt_pixels"] = p.gt_pixels;
  j["evaluated_pixels"] = p.range_pixels;
  j["sgbm"] = {{"num_disparities", sgbm_opt.num_disparities},
               {"block_size", sgbm_opt.block_size},
               {"dense", statsJson(sd, p.sgbm_ms / p.n)},
               {"valid_only", statsJson(sv, p.sgbm_ms / p.n)}};
  return j;
}

constexpr char kCsvHeader[] =
    "method,row,bad1_percent,bad3_percent,bad5_percent,mae_px,rmse_px,"
    "mean_sigma_aleatoric_px,mean_sigma_epistemic_px,density,ms_per_pair,"
    "auc_combined,auc_aleatoric,auc_epistemic,auc_random,auc_optimum,ratio_combined,"
    "ratio_aleatoric,ratio_combined_if_calibrated,bad3_at_sgbm_density_percent,sigma_scale,"
    "coverage1_combined,"
    "coverage2_combined,nll_combined,coverage1_aleatoric,coverage2_aleatoric,"
    "nll_aleatoric,coverage1_epistemic,coverage2_epistemic,nll_epistemic,"
    "grid_disparity,grid_sigma_aleatoric,grid_sigma_epistemic\n";
// The uncertainty columns of a row without sigmas (SGBM, or a model with no evaluated pixel).
constexpr char kNoUncertaintyCsv[] = ",,,,,,,,,,,,,,,,,,";

// A grid ratio for the tables: the worst of the four, "-" when nothing was measured.
std::string gridText(const GridAccumulator& g) {
  return g.count() > 0 ? f2(g.mean().worst()) : "-";
}
std::string gridCsv(const GridAccumulator& g) {
  return g.count() > 0 ? std::to_string(g.mean().worst()) : "";
}
nlohmann::json gridJson(const GridAccumulator& g) {
  if (g.count() == 0) return nullptr;
  const GridRatios m = g.mean();
  return {{"worst", m.worst()}, {"x2", m.x2}, {"x4", m.x4}, {"x8", m.x8},
          {"y2", m.y2},         {"y4", m.y4}, {"y8", m.y8}, {"maps", g.count()}};
}

// The mean network scale of the pairs (1 when none ran).
double meanScale(const std::vector<ModelRun>& runs) {
  for (const auto& r : runs)
    if (r.pairs > 0) return r.scale_sum / r.pairs;
  return 1.0;
}

// table.md up to the header of Table 1: the settings and one line per model.
void writePreface(Report& rep, const EvalConfig& c, const std::vector<ModelRun>& runs,
                  const PassTotals& p, double max_disp, const SgbmOptions& sgbm_opt,
                  const std::string& mask_text) {
  rep.md << "# evaluate: " << c.kind << " (" << p.n << " pairs)\n\n"
         << "- root: `" << c.root << "`\n";
  if (c.so.max_input_pixels > 0)
    rep.md << "- network input: the node's pixel budget of " << c.so.max_input_pixels
           << " px (per pair min(" << c.so.input_scale << ", sqrt(budget / pixels)), mean scale "
           << f2(meanScale(runs), 3) << "), outputs upsampled to each pair's size ("
           << upsampleMethodName(c.so.upsampling) << ") and scored there; SGBM at scale "
           << c.so.input_scale << "\n";
  rep.md << "- input scale " << c.so.input_scale << " (network and SGBM); evaluated: GT < "
         << f2(max_disp, 1) << " px, " << mask_text << "; " << p.range_pixels << " of "
         << p.gt_pixels << " GT pixels ("
         << f2(100.0 * p.range_pixels / std::max(1LL, p.gt_pixels), 1) << "%) are in range\n"
         << "- T = " << c.so.num_samples << " samples (" << samplingName(c.so.antithetic)
         << " draws), seed " << c.so.seed
         << "; errors pooled over all pixels of all pairs (not per-image means)\n"
         << "- SGBM: OpenCV StereoSGBM MODE_SGBM_3WAY, blockSize 5, numDisparities "
         << sgbm_opt.num_disparities << ", P1 = 600, P2 = 2400, run in this evaluation\n";
  for (const auto& r : runs) {
    const auto& m = r.model->meta();
    rep.md << "- model `" << r.label << "`: " << variantName(r.model->options().variant) << ", "
           << r.model->options().preset << " preset, range " << r.model->options().max_disparity
           << " px, " << m.steps << " training steps"
           << (m.random_weights ? " (**UNTRAINED random weights**)" : "") << ", T run "
           << r.samples_run << "\n";
  }
  rep.md << "\n## Disparity error (Table 1)\n\n"
         << "| method | >1 px % | >3 px % | >5 px % | MAE px | RMSE px | mean aleatoric sigma px | "
            "mean epistemic sigma px | density % | ms/pair |\n"
         << "|---|---|---|---|---|---|---|---|---|---|\n";
}

// The headers of the uncertainty, calibration and (with --shifts) domain-shift sections.
void writeSectionHeaders(Report& rep, const EvalConfig& c, double sgbm_density) {
  rep.unc << "\n## Uncertainty quality (sparsification of the >3 px error)\n\n"
          << "AUC: area under the >3 px rate (fraction) vs kept density, pixels removed by "
             "decreasing sigma; random order = the overall rate; optimum = eps + (1 - eps) ln(1 - "
             "eps). Ratio = AUC / optimum (1 is perfect). If calibrated: the combined ratio that "
             "sorting by the same sigma would reach if the errors followed the stated Laplace with "
             "that sigma (expected values, the expected >3 px rate in brackets): the ratio a "
             "perfectly calibrated sigma of this sharpness gives. Last columns: the >3 px rate of "
             "the "
          << f2(100.0 * sgbm_density, 1)
          << "% most certain pixels (SGBM's valid density) vs SGBM valid-only.\n\n"
          << "| model | AUC combined | AUC aleatoric | AUC epistemic | AUC random | AUC optimum | "
             "ratio combined | ratio aleatoric | ratio combined if calibrated | >3 px % at SGBM "
             "density | SGBM valid-only >3 px % |\n|---|---|---|---|---|---|---|---|---|---|---|\n";
  rep.cal << "\n## Calibration\n\n"
          << "Stated predictive distribution: a Laplace centred on the disparity with variance "
             "sigma^2 (scale b = sigma / sqrt 2; the aleatoric head models a Laplace residual), so "
             "the +-1 sigma interval should hold "
          << f2(100 * laplaceCoverage(1.0), 1) << "% of the errors and +-2 sigma "
          << f2(100 * laplaceCoverage(2.0), 1)
          << "%. NLL: mean -ln p(error) in nats per pixel (density per px; sigma floored at "
          << kNllSigmaFloor
          << " px). Coverage error: mean |observed - nominal| over central intervals of 5%, "
             "10%, ..., 95% (reliability_*.png). sigma_scale: the checkpoint's post-hoc factor "
             "(fitted by `calibrate` on the synthetic val split, never on this set); rows with "
             "scale 1 show the raw network when it is not 1.\n\n"
          << "| model | sigma | sigma_scale | +-1 sigma % (nominal "
          << f2(100 * laplaceCoverage(1.0), 1) << ") | +-2 sigma % (nominal "
          << f2(100 * laplaceCoverage(2.0), 1)
          << ") | NLL | coverage error % |\n|---|---|---|---|---|---|---|\n";
  if (!c.shifts.empty()) {
    rep.shift_md << "\n## Domain shift (the same pairs, changed inputs)\n\n"
                 << "noise: Gaussian, std " << c.shift_opt.noise_sigma
                 << " grey levels, independent per view; blur: Gaussian, std "
                 << c.shift_opt.blur_sigma
                 << " px; invert: 255 - v; flip: left and right swapped and mirrored (GT warped to "
                    "the other view, its occlusion mask likewise); grey: both views in grey (luma), as "
                    "a mono image_rect reaches the node. x clean: ratio to the clean images.\n\n"
                 << "| model | shift | mean epistemic sigma px | x clean | mean aleatoric sigma "
                    "px | x clean | >3 px % | MAE px | evaluated pixels |\n"
                 << "|---|---|---|---|---|---|---|---|---|\n";
  }
}

// Sparsification AUCs of one model's sigmas (its row of the uncertainty table); returns the
// first uncertainty columns of its CSV row.
std::string writeSparsificationAuc(Report& rep, const ModelRun& r, const ErrorStats& st,
                                   const EvalConfig& c, const ErrorStats& sv, nlohmann::json& mj) {
  const double sgbm_density = sv.density();
  const auto& e = r.acc.absErrors();
  const double eps = st.bad3 / 100.0;
  const auto cc = sparsify(e, r.acc.sigmaCombined(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const auto ca = sparsify(e, r.acc.sigmaAleatoric(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const auto ce = sparsify(e, r.acc.sigmaEpistemic(), SparsifyMetric::kBad3, c.steps, c.so.seed);
  const double opt = optimalBadAuc(eps);
  const double at_sgbm =
      sgbm_density > 0 ? badRateAtDensity(e, r.acc.sigmaCombined(), sgbm_density, 3.0, c.so.seed)
                       : 0.0;
  auto ratio = [&](double auc) { return opt > 0 ? auc / opt : 0.0; };
  const ExpectedSparsification cal = calibratedSparsify(r.acc.sigmaCombined(), 3.0, c.steps);
  rep.unc << "| `" << r.label << "` | " << f2(cc.auc, 4) << " | " << f2(ca.auc, 4) << " | "
          << f2(ce.auc, 4) << " | " << f2(eps, 4) << " | " << f2(opt, 4) << " | "
          << f2(ratio(cc.auc)) << " | " << f2(ratio(ca.auc)) << " | "
          << (cal.eps > 0.0 ? f2(cal.ratio) + " (" + f2(100.0 * cal.eps, 1) + "%)"
                            : std::string("- (sigma 0)"))
          << " | " << f2(100.0 * at_sgbm) << " | " << f2(sv.bad3) << " |\n";
  mj["auc_combined"] = cc.auc;
  mj["auc_aleatoric"] = ca.auc;
  mj["auc_epistemic"] = ce.auc;
  mj["auc_random"] = eps;
  mj["auc_optimum"] = opt;
  mj["ratio_combined"] = ratio(cc.auc);
  mj["ratio_aleatoric"] = ratio(ca.auc);
  mj["ratio_combined_if_calibrated"] = cal.ratio;
  mj["bad3_expected_if_calibrated"] = cal.eps;
  mj["bad3_at_sgbm_density_percent"] = 100.0 * at_sgbm;
  return std::to_string(cc.auc) + "," + std::to_string(ca.auc) + "," + std::to_string(ce.auc) +
         "," + std::to_string(eps) + "," + std::to_string(opt) + "," +
         std::to_string(ratio(cc.auc)) + "," + std::to_string(ratio(ca.auc)) + "," +
         std::to_string(cal.ratio) + "," + std::to_string(100.0 * at_sgbm);
}

// Calibration rows and reliability_*.png of one model; appends its calibration CSV columns to
// `ucsv` and returns the plot's file name.
std::string writeCalibration(Report& rep, const ModelRun& r, const std::string& kind,
                             const fs::path& out, nlohmann::json& mj, std::string& ucsv) {
  const auto& e = r.acc.absErrors();
  // Calibration of the published sigmas (which include the checkpoint's sigma_scale) and,
  // when that is not 1, of the raw network's (published / sigma_scale).
  const double c = r.model->meta().sigma_scale;
  const std::pair<const char*, const std::vector<float>*> sigmas[] = {
      {"combined", &r.acc.sigmaCombined()},
      {"aleatoric", &r.acc.sigmaAleatoric()},
      {"epistemic", &r.acc.sigmaEpistemic()}};
  mj["sigma_scale"] = c;
  ucsv += "," + std::to_string(c);
  std::vector<PlotSeries> rel;
  int ri = 0;
  for (const auto& [name, v] : sigmas) {
    const CalibrationStats published = calibrationStats(e, *v);
    mj["calibration"][name] = calibrationJson(published);
    mj["calibration_raw"][name] = calibrationJson(calibrationStats(e, *v, 1.0 / c));
    if (c != 1.0)
      rep.cal << calibrationRow("`" + r.label + "`", name, 1.0, calibrationStats(e, *v, 1.0 / c));
    rep.cal << calibrationRow("`" + r.label + "`", name, c, published);
    ucsv += "," + std::to_string(published.coverage1) + "," + std::to_string(published.coverage2) +
            "," + std::to_string(published.nll);
    const ReliabilityCurve rc = reliabilityCurve(e, *v);
    rel.push_back({std::string(name) + " sigma", rc.nominal, rc.observed, plotColor(ri++), false});
    if (c != 1.0 && std::string(name) == "combined") {
      const ReliabilityCurve raw = reliabilityCurve(e, *v, 1.0 / c);
      rel.push_back({"combined, raw (scale 1)", raw.nominal, raw.observed, plotColor(4), true});
    }
  }
  rel.push_back({"ideal", {0.05, 0.95}, {0.05, 0.95}, plotColor(7), true});
  const std::string rp = "reliability_" + r.label + ".png";
  writePng(out / rp, linePlot(rel, PlotAxes{"Reliability: " + r.label + " on " + kind,
                                            "nominal coverage of the central interval",
                                            "observed fraction of errors inside",
                                            false,
                                            {560, 380}}));
  return rp;
}

// Notes on a model whose epistemic or aleatoric sigma is 0 (its AUCs are random-order).
void addModelNotes(Report& rep, const ModelRun& r) {
  if (!r.model->options().isBayesian())
    rep.notes.push_back("`" + r.label +
                        "` is deterministic: its epistemic sigma is 0, so its epistemic-only "
                        "order is random (ties are broken randomly) and that AUC equals the "
                        "random one up to sampling noise.");
  if (!r.model->options().hasAleatoric())
    rep.notes.push_back("`" + r.label +
                        "` predicts no aleatoric variance: its aleatoric and combined sigma are "
                        "0 and those AUCs are random-order too.");
}

// sparsification_*.png (Fig. 4) and hist_*.png (Fig. 3) of one model; returns their file names.
std::pair<std::string, std::string> writeErrorPlots(const ModelRun& r, const ErrorStats& st,
                                                    const EvalConfig& c, const fs::path& out) {
  const auto& e = r.acc.absErrors();
  // Fig. 4: MAE vs density for each sigma and the oracle.
  std::vector<PlotSeries> series;
  const std::pair<const char*, const std::vector<float>*> sig[] = {
      {"combined sigma", &r.acc.sigmaCombined()},
      {"aleatoric sigma", &r.acc.sigmaAleatoric()},
      {"epistemic sigma", &r.acc.sigmaEpistemic()}};
  int ci = 0;
  for (const auto& [name, v] : sig) {
    const auto sc = sparsify(e, *v, SparsifyMetric::kMae, c.steps, c.so.seed);
    series.push_back({name, sc.density, sc.value, plotColor(ci++), false});
  }
  const auto oc = oracleSparsify(e, SparsifyMetric::kMae, c.steps);
  series.push_back({"oracle (by true error)", oc.density, oc.value, plotColor(3), true});
  series.push_back({"random order", {0.0, 1.0}, {st.mae, st.mae}, plotColor(7), true});
  const std::string sp = "sparsification_" + r.label + ".png";
  writePng(out / sp, linePlot(series, PlotAxes{"Sparsification: " + r.label + " on " + c.kind,
                                               "density (fraction of pixels kept)",
                                               "MAE of kept pixels (px)",
                                               false,
                                               {560, 380}}));
  // Fig. 3: error vs combined sigma.
  const double ms_hi = std::max(0.5, percentile(r.acc.sigmaCombined(), 99.5));
  const double me_hi = std::max(2.0, percentile(e, 99.0));
  const std::string hp = "hist_" + r.label + ".png";
  writePng(out / hp, errorSigmaHistogram(e, r.acc.sigmaCombined(), ms_hi, me_hi,
                                         "Error vs combined sigma: " + r.label, 60, {520, 440}));
  return {sp, hp};
}

// One model's rows of the domain-shift table (the clean pass first) and their JSON.
void writeShiftRows(Report& rep, const ModelRun& r, const ErrorStats& st,
                    const std::vector<DomainShift>& shifts, nlohmann::json& mj) {
  for (size_t k = 0; k < shifts.size(); ++k) {
    if (k == 0) {
      // The clean pass is the reference row.
      mj["shifts"]["none"] = {{"mean_sigma_epistemic_px", st.mean_sigma_epistemic},
                              {"mean_sigma_aleatoric_px", st.mean_sigma_aleatoric},
                              {"bad3_percent", st.bad3},
                              {"mae_px", st.mae},
                              {"pixels", st.pixels}};
      rep.shift_md << "| `" << r.label << "` | none | " << f2(st.mean_sigma_epistemic, 4)
                   << " | 1.00 | " << f2(st.mean_sigma_aleatoric, 3) << " | 1.00 | " << f2(st.bad3)
                   << " | " << f2(st.mae) << " | " << st.pixels << " |\n";
    }
    const ErrorStats t = r.shift_acc[k].stats();
    auto ratio = [](double a, double b) { return b > 0 ? a / b : 0.0; };
    const double re = ratio(t.mean_sigma_epistemic, st.mean_sigma_epistemic);
    const double ra = ratio(t.mean_sigma_aleatoric, st.mean_sigma_aleatoric);
    mj["shifts"][shiftName(shifts[k])] = {{"mean_sigma_epistemic_px", t.mean_sigma_epistemic},
                                          {"mean_sigma_aleatoric_px", t.mean_sigma_aleatoric},
                                          {"epistemic_ratio_to_clean", re},
                                          {"aleatoric_ratio_to_clean", ra},
                                          {"bad3_percent", t.bad3},
                                          {"mae_px", t.mae},
                                          {"pixels", t.pixels}};
    rep.shift_md << "| `" << r.label << "` | " << shiftName(shifts[k]) << " | "
                 << f2(t.mean_sigma_epistemic, 4) << " | " << f2(re) << " | "
                 << f2(t.mean_sigma_aleatoric, 3) << " | " << f2(ra) << " | " << f2(t.bad3) << " | "
                 << f2(t.mae) << " | " << t.pixels << " |\n";
  }
}

// Everything about one model: its Table 1 row, uncertainty quality, plots, shifts, CSV and JSON.
void writeModel(Report& rep, const ModelRun& r, const EvalConfig& c, const ErrorStats& sv,
                const fs::path& out) {
  const ErrorStats st = r.acc.stats();
  const double ms = r.pairs > 0 ? r.ms_sum / r.pairs : 0.0;
  rep.md << mdRow("`" + r.label + "`", st, ms, true);
  nlohmann::json mj = statsJson(st, ms);
  mj["spec"] = r.spec;
  mj["variant"] = variantName(r.model->options().variant);
  mj["training_steps"] = r.model->meta().steps;
  mj["hints"] = hintSourceName(r.model->hintSource());
  mj["random_weights"] = r.model->meta().random_weights;
  std::string ucsv = kNoUncertaintyCsv;
  if (st.pixels > 0) {
    ucsv = writeSparsificationAuc(rep, r, st, c, sv, mj);
    const std::string rp = writeCalibration(rep, r, c.kind, out, mj, ucsv);
    addModelNotes(rep, r);
    const auto [sp, hp] = writeErrorPlots(r, st, c, out);
    mj["plots"] = {sp, hp, rp};
  }
  writeShiftRows(rep, r, st, c.shifts, mj);
  mj["grid"] = {{"disparity", gridJson(r.grid_d)},
                {"sigma_aleatoric", gridJson(r.grid_a)},
                {"sigma_epistemic", gridJson(r.grid_e)}};
  mj["mean_network_scale"] = r.pairs > 0 ? r.scale_sum / r.pairs : 1.0;
  rep.grid << "| `" << r.label << "` | " << gridText(r.grid_d) << " | " << gridText(r.grid_a)
           << " | " << gridText(r.grid_e) << " |\n";
  rep.csv << csvRow(r.label, "dense", st, ms, ucsv,
                    gridCsv(r.grid_d) + "," + gridCsv(r.grid_a) + "," + gridCsv(r.grid_e));
  rep.j["models"][r.label] = mj;
}

// The --fidelity section: per model, propagation and each MC T against MC with the largest T.
void writeFidelity(Report& rep, const std::vector<ModelRun>& runs, const EvalConfig& c, size_t n) {
  const std::vector<int>& fid_t = c.fid_t;
  rep.md << "\n## Fidelity: propagation vs Monte-Carlo (epistemic sigma)\n\n"
         << "Each MC row has its own seed. Pearson: pixel-wise correlation (pooled over the "
            "evaluated pixels of all pairs) of the row's epistemic sigma with the MC row of the "
            "largest T. AUC: sparsification of the >3 px rate (as above) by the epistemic and by "
            "the combined sigma; ratios to MC T="
         << fid_t.front() << ".\n\n"
         << "| model | mode | ms/pair | Pearson epistemic sigma vs MC T=" << fid_t.back()
         << " | AUC epistemic | AUC combined | AUC epistemic / MC T=" << fid_t.front()
         << " | AUC combined / MC T=" << fid_t.front() << " |\n|---|---|---|---|---|---|---|---|\n";
  for (const auto& r : runs) {
    if (r.fidelity.empty() || n == 0) continue;
    std::vector<double> ae, ac;
    for (const auto& f : r.fidelity) {
      const auto& e = f.acc.absErrors();
      ae.push_back(
          e.empty()
              ? 0.0
              : sparsify(e, f.acc.sigmaEpistemic(), SparsifyMetric::kBad3, c.steps, c.so.seed).auc);
      ac.push_back(
          e.empty()
              ? 0.0
              : sparsify(e, f.acc.sigmaCombined(), SparsifyMetric::kBad3, c.steps, c.so.seed).auc);
    }
    for (size_t k = 0; k < r.fidelity.size(); ++k) {
      const auto& f = r.fidelity[k];
      auto rel = [](double x, double ref) { return ref > 0 ? x / ref : 0.0; };
      rep.md << "| `" << r.label << "` | " << f.name << " | " << f2(f.ms_sum / n, 0) << " | "
             << f2(f.pearson(), 3) << " | " << f2(ae[k], 4) << " | " << f2(ac[k], 4) << " | "
             << f2(rel(ae[k], ae[1]), 3) << " | " << f2(rel(ac[k], ac[1]), 3) << " |\n";
      rep.j["models"][r.label]["fidelity"].push_back({{"mode", f.name},
                                                      {"ms_per_pair", f.ms_sum / n},
                                                      {"pearson_epistemic_sigma", f.pearson()},
                                                      {"auc_epistemic", ae[k]},
                                                      {"auc_combined", ac[k]}});
    }
  }
}

// Fig. 5: std of repeated estimates of the first pair against T, per stochastic model.
void writeConvergence(Report& rep, const std::vector<ModelRun>& runs, const EvalConfig& c,
                      const PassTotals& p, const fs::path& out) {
  rep.md << "\n## Convergence (std of " << c.conv_repeats << " repeated estimates of `"
         << p.conv_sample.name << "` against T, mean over evaluated pixels)\n\n"
         << "| model | T | std of disparity px | std of combined sigma px |\n|---|---|---|---|\n";
  for (const auto& r : runs) {
    if (!r.model->stochastic()) continue;
    PlotSeries sd_series{"std of disparity", {}, {}, plotColor(0), false};
    PlotSeries ss_series{"std of combined sigma", {}, {}, plotColor(1), false};
    for (int t : c.conv_t) {
      const auto [s_d, s_s] =
          repeatStd(r.model, c.so, t, c.conv_repeats, p.conv_sample, p.conv_mask);
      sd_series.x.push_back(t), sd_series.y.push_back(s_d);
      ss_series.x.push_back(t), ss_series.y.push_back(s_s);
      rep.md << "| `" << r.label << "` | " << t << " | " << f2(s_d, 4) << " | " << f2(s_s, 4)
             << " |\n";
      rep.j["models"][r.label]["convergence"].push_back(
          {{"samples", t}, {"std_disparity_px", s_d}, {"std_sigma_px", s_s}});
      std::cerr << "evaluate: convergence " << r.label << " T=" << t << "\n";
    }
    const std::string cp = "convergence_" + r.label + ".png";
    writePng(out / cp, linePlot({sd_series, ss_series},
                                PlotAxes{"Convergence: " + r.label + " on " + p.conv_sample.name,
                                         "T (Monte-Carlo samples, log scale)",
                                         "std over repeats (px)",
                                         true,
                                         {560, 380}}));
  }
}

// table.md, table.csv and summary.json in `out`, and the one-line summary on stdout.
void writeReport(const EvalConfig& c, const std::vector<ModelRun>& runs, const PassTotals& p,
                 double max_disp, const SgbmOptions& sgbm_opt, const fs::path& out) {
  // Tables and uncertainty quality.
  const ErrorStats sd = p.sgbm_dense.stats(), sv = p.sgbm_valid.stats();
  const double sgbm_density = sv.density();
  const size_t n = p.n;
  const std::string mask_text = maskText(p.masked_pairs, n);
  Report rep;
  rep.j = summaryJson(c, p, max_disp, sgbm_opt, mask_text, sd, sv);
  rep.csv << kCsvHeader;
  writePreface(rep, c, runs, p, max_disp, sgbm_opt, mask_text);
  writeSectionHeaders(rep, c, sgbm_density);
  for (const auto& r : runs) writeModel(rep, r, c, sv, out);
  rep.md << mdRow("SGBM (dense, invalid filled from the left)", sd, p.sgbm_ms / n, false)
         << mdRow("SGBM (valid only, density " + f2(100.0 * sgbm_density, 1) + "%)", sv,
                  p.sgbm_ms / n, false);
  rep.csv << csvRow("SGBM", "dense_filled", sd, p.sgbm_ms / n, kNoUncertaintyCsv,
                    gridCsv(p.sgbm_grid) + ",,")
          << csvRow("SGBM", "valid_only", sv, p.sgbm_ms / n, kNoUncertaintyCsv, ",,");
  rep.j["sgbm"]["grid_disparity"] = gridJson(p.sgbm_grid);
  const ErrorStats pd = p.padded_dense.stats(), pv = p.padded_valid.stats();
  rep.md << mdRow("(context) SGBM left-padded like the hints (dense, filled from the left)", pd,
                  p.sgbm_ms / n, false)
         << mdRow("(context) SGBM left-padded (valid only, density " + f2(100.0 * pv.density(), 1) +
                      "%)",
                  pv, p.sgbm_ms / n, false);
  rep.csv << csvRow("SGBM_padded", "dense_filled", pd, p.sgbm_ms / n, kNoUncertaintyCsv, ",,")
          << csvRow("SGBM_padded", "valid_only", pv, p.sgbm_ms / n, kNoUncertaintyCsv, ",,");
  rep.j["sgbm_padded"] = {{"dense", statsJson(pd, p.sgbm_ms / n)},
                          {"valid_only", statsJson(pv, p.sgbm_ms / n)}};
  rep.md << "\nDensity: share of the evaluated pixels with a disparity (the network is dense). "
            "SGBM is OpenCV's as stereo_image_proc runs it: no disparity in the leftmost "
            "numDisparities columns. The guided models' hints pad both views on the left by that "
            "many replicated columns first; the left-padded SGBM rows show what that padding gives "
            "SGBM itself (its ms/pair is not timed separately).\n"
         << rep.unc.str() << rep.cal.str() << rep.shift_md.str();
  rep.md << "\n## Grid (a regular dot pattern of the network's strided stages)\n\n"
         << "Per output map (at the pair's size): the power of the map minus its Gaussian blur "
            "(sigma 4 px) at the periods of 2, 4 and 8 network px (px of the map / the pair's "
            "network scale) along x and y, over the median power of the neighbouring "
            "frequencies, the largest of the six, mean over pairs (~1: no grid; SGBM's at the "
            "pair's own scale).\n\n"
         << "| method | disparity | aleatoric sigma | epistemic sigma |\n|---|---|---|---|\n"
         << rep.grid.str() << "| SGBM (dense) | " << gridText(p.sgbm_grid) << " | - | - |\n";
  for (const auto& note : rep.notes) rep.md << "\n" << note << "\n";

  if (c.fidelity) writeFidelity(rep, runs, c, n);
  // Fig. 5: std of repeated estimates against T.
  if (c.convergence && n > 0) writeConvergence(rep, runs, c, p, out);
  rep.md << "\n## Plots\n\n";
  for (const auto& r : runs)
    if (rep.j["models"][r.label].contains("plots"))
      for (const auto& pf : rep.j["models"][r.label]["plots"])
        rep.md << "![](" << pf.get<std::string>() << ")\n";
  for (const auto& pf : p.panel_files) rep.md << "![](" << pf << ")\n";
  std::ofstream((out / "table.md").string()) << rep.md.str();
  std::ofstream((out / "table.csv").string()) << rep.csv.str();
  std::ofstream((out / "summary.json").string()) << rep.j.dump(2) << "\n";
  std::cout << "evaluate: " << c.kind << ", " << n << " pairs, SGBM dense >3 px " << f2(sd.bad3)
            << "%, valid-only " << f2(sv.bad3) << "% at " << f2(100 * sgbm_density, 1)
            << "% density";
  for (const auto& r : runs)
    std::cout << "; " << r.label << " >3 px " << f2(r.acc.stats().bad3) << "%";
  std::cout << " -> " << c.out_dir << "\n";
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
                    OutputFlags::names()),
              {"--convergence", "--fidelity", "--bf16-3d"});
    const EvalConfig c = parseConfig(a);
    if (const auto w = requestBf16Conv3d(c.bf16_3d); !w.empty())
      std::cerr << "evaluate: warning: " << w << "\n";
    const auto dataset = openDataset(c.kind, c.root);
    std::vector<ModelRun> runs = loadModels(c);
    const int min_range = minRange(runs);
    const double max_disp = a.real("--max-disparity", min_range / c.so.input_scale, 1e-3, 1e5);
    SgbmOptions sgbm_opt;
    sgbm_opt.num_disparities = (min_range + 15) / 16 * 16;
    sgbm_opt.scale = c.so.input_scale;
    sgbm_opt.validate();

    fs::create_directories(c.out_dir);
    const fs::path out(c.out_dir);
    const PassTotals p = evaluatePairs(*dataset, c, max_disp, sgbm_opt, runs, out);
    if (p.n > 0 && p.range_pixels == 0)
      throw InputError(c.kind + " '" + c.root + "': no ground-truth pixel to evaluate in " +
                       std::to_string(p.n) + " pair(s) (" + std::to_string(p.gt_pixels) +
                       " valid GT pixels, none finite and in (0, " + f2(max_disp, 1) +
                       ") px): check the GT files and --max-disparity");
    writeReport(c, runs, p, max_disp, sgbm_opt, out);
    return 0;
  });
}
