// infer: disparity + aleatoric/epistemic variance of one rectified pair, written to a folder.
#include <fcntl.h>
#include <unistd.h>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <nlohmann/json.hpp>
#include <opencv2/imgcodecs.hpp>

#include "bayes_stereo/lab/cli_args.hpp"
#include "bayes_stereo/lab/colormap.hpp"
#include "bayes_stereo/lab/pfm_io.hpp"
#include "bayes_stereo/runtime/cpu_runtime.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/memory_budget.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

using namespace bayes_stereo::core;
namespace fs = std::filesystem;

namespace {
constexpr double kMinScale = 0.05;
constexpr double kDefaultBudgetGb = 8.0;

void usage() {
  std::cout
      << "infer --left L --right R --model M --out DIR [--samples 8] [--seed 0]\n"
         "      [--workers 2] [--threads-per-worker N] [--scale 1.0] [--memory-budget-gb 8]\n"
         "      [--gt GT.pfm|GT.png [--gt-scale 1]] [--hints sgbm|none (guided models; default "
         "sgbm)]\n"
         "      [--uncertainty-mode mc|propagation] [--bf16-3d (3D convs in bfloat16)]\n"
         "      [--sampling independent|antithetic (MC draws; default independent)]\n"
         "      [--propagation-correlation L (head levels; default: the checkpoint's)]\n"
         "      [--propagation-variance-scale K (on the propagated epistemic variance; default:\n"
         "       the checkpoint's)]\n"
         "      [--propagation-method channel_mean_field|full (propagation mode; full: every\n"
         "       channel's variance, for the fidelity comparison; default channel_mean_field)]\n"
         "      [--weight-cache-mib N (MC's cache of drawn weights; 0 = off; default 16)]\n"
         "      [--max-input-pixels N (the node's pixel budget; default 0 = none)]\n"
         "      [--upsampling bilinear|joint_bilateral (to the input size; joint_bilateral\n"
         "       upsamples from the network's own output grid, guided by the left image)]\n"
         "      [--jbu-sigma-colour 12] [--jbu-sigma-space 1]\n"
         "      [--softargmin-window K (head levels; default: the checkpoint's)]\n"
         "  M: a checkpoint (models/*.pt) or random:<variant>:<preset> (untrained weights)\n"
         "  writes disparity.pfm, aleatoric_variance.pfm, epistemic_variance.pfm,\n"
         "  variance.pfm, disparity.png, aleatoric_std.png, epistemic_std.png, summary.json\n";
}

cv::Mat readImage(const std::string& path, const char* which) {
  if (!fs::is_regular_file(path))
    throw InputError(std::string(which) + " image '" + path + "' does not exist");
  cv::Mat img;
  {
    // libpng/libjpeg print their own line for a corrupt file before OpenCV returns an empty
    // image; the user gets ours alone (one line per error).
    std::fflush(stderr);
    const int saved = dup(2);
    const int null_fd = open("/dev/null", O_WRONLY);
    if (saved >= 0 && null_fd >= 0) dup2(null_fd, 2);
    try {
      img = cv::imread(path, cv::IMREAD_COLOR);
    } catch (...) {
      img.release();
    }
    std::fflush(stderr);
    if (saved >= 0) {
      dup2(saved, 2);
      close(saved);
    }
    if (null_fd >= 0) close(null_fd);
  }
  if (img.empty())
    throw InputError(std::string(which) + " image '" + path + "' cannot be read as an image");
  return img;
}

// Ground truth (px after dividing by `gt_scale`): one channel, the left image's size, with at
// least one valid (finite, > 0) pixel. Checked before the inference.
cv::Mat readGt(const std::string& path, cv::Size size, double gt_scale, std::string& path_out) {
  path_out = path;
  if (!fs::is_regular_file(path)) throw InputError("ground truth '" + path + "' does not exist");
  cv::Mat gt = path.size() > 4 && path.substr(path.size() - 4) == ".pfm"
                   ? readPfm(path)
                   : cv::imread(path, cv::IMREAD_UNCHANGED);
  if (gt.empty()) throw InputError("ground truth '" + path + "' cannot be read");
  if (gt.channels() != 1)
    throw InputError("ground truth '" + path + "' has " + std::to_string(gt.channels()) +
                     " channels; expected a single-channel disparity map");
  if (gt.size() != size)
    throw InputError("ground truth '" + path + "' is " + std::to_string(gt.cols) + "x" +
                     std::to_string(gt.rows) + ", not the size of the left image (" +
                     std::to_string(size.width) + "x" + std::to_string(size.height) + ")");
  gt.convertTo(gt, CV_32F, 1.0 / gt_scale);
  int valid = 0;
  for (int y = 0; y < gt.rows; ++y)
    for (int x = 0; x < gt.cols; ++x) {
      const float g = gt.at<float>(y, x);
      valid += std::isfinite(g) && g > 0.0f;
    }
  if (valid == 0)
    throw InputError("ground truth '" + path +
                     "' has no valid pixel (every value is non-finite or <= 0)");
  return gt;
}

cv::Mat sqrtOf(const cv::Mat& v) {
  cv::Mat s;
  cv::sqrt(cv::max(v, 0.0), s);
  return s;
}

/// Settings of one run, read from the command line.
struct InferConfig {
  std::string left_path, right_path, model_spec, out_dir;
  SamplerOptions so;
  HintSource hint_source = HintSource::kSgbm;
  double gt_scale = 1.0;         ///< ground-truth file value per px
  double budget = 0.0;           ///< memory budget (bytes)
  bool bf16_3d = false;          ///< --bf16-3d: 3D convs in bfloat16 (setBf16Conv3dEnabled)
  PropagationFlags propagation;  ///< --propagation-correlation, --propagation-variance-scale
  InferenceFlags inference;      ///< --propagation-method, --weight-cache-mib
  OutputFlags output;            ///< --max-input-pixels, --upsampling, --softargmin-window, ...
};

// Every flag but --gt (read with the images), in the order the tool has always read them, so the
// first bad flag is still the one reported; proves --out writable.
InferConfig parseConfig(const CliArgs& a) {
  InferConfig c;
  c.left_path = a.str("--left");
  c.right_path = a.str("--right");
  c.model_spec = a.str("--model");
  c.out_dir = a.str("--out");
  c.so = readSamplerFlags(a);
  SamplerOptions& so = c.so;
  so.input_scale = a.real("--scale", 1.0, kMinScale, 1.0);
  c.output = OutputFlags::read(a);
  c.output.applyTo(so);
  so.uncertainty_mode = parseUncertaintyMode(a.str("--uncertainty-mode", "mc"));
  so.antithetic = parseSampling(a.str("--sampling", samplingName(so.antithetic)));
  so.validate();
  c.hint_source = parseHintSource(a.str("--hints", "sgbm"));
  c.bf16_3d = a.has("--bf16-3d");
  c.gt_scale = a.real("--gt-scale", 1.0, 1e-6, 1e6);
  c.budget = a.real("--memory-budget-gb", kDefaultBudgetGb, 0.1, 1e4) * 1e9;
  c.propagation = PropagationFlags::read(a);
  c.inference = InferenceFlags::read(a);
  ensureWritableDir("--out", c.out_dir);  // before the work, not after it
  return c;
}

// The maps: PFM (px, px^2) and colourised PNG of the disparity and the two sigmas `sa`, `se`.
void writeMaps(const fs::path& d, const StereoEstimate& r, const cv::Mat& sa, const cv::Mat& se) {
  writePfm((d / "disparity.pfm").string(), r.disparity);
  writePfm((d / "aleatoric_variance.pfm").string(), r.aleatoric_variance);
  writePfm((d / "epistemic_variance.pfm").string(), r.epistemic_variance);
  writePfm((d / "variance.pfm").string(), r.variance);
  cv::imwrite((d / "disparity.png").string(),
              colorizeWithBar(r.disparity, 0.0, upperPercentile(r.disparity, 99.5), "px"));
  cv::imwrite((d / "aleatoric_std.png").string(),
              colorizeWithBar(sa, 0.0, upperPercentile(sa, 99.0), "px"));
  cv::imwrite((d / "epistemic_std.png").string(),
              colorizeWithBar(se, 0.0, std::max(1e-3, upperPercentile(se, 99.0)), "px"));
}

// summary.json without the ground-truth errors.
nlohmann::json summaryJson(const InferConfig& c, const StereoModel& model, const StereoEstimate& r,
                           cv::Size size, const cv::Mat& sa, const cv::Mat& se) {
  const auto& mo = model.options();
  const SamplerOptions& so = c.so;
  nlohmann::json j;
  j["model"] = c.model_spec;
  j["model_name"] = model.meta().name;
  j["random_weights"] = model.meta().random_weights;
  if (model.meta().random_weights)
    j["warning"] = "UNTRAINED MODEL: random weights, outputs are not meaningful";
  j["training"] = model.meta().training;
  j["training_steps"] = model.meta().steps;
  j["variant"] = variantName(mo.variant);
  j["preset"] = mo.preset;
  j["max_disparity_px"] = mo.max_disparity;
  j["samples_requested"] = so.num_samples;
  j["samples_run"] = r.samples;
  j["uncertainty_mode"] = uncertaintyModeName(so.uncertainty_mode);
  j["bf16_3d"] = bf16Conv3dActive();
  j["workers"] = so.num_workers;
  j["threads_per_worker"] = so.threads_per_worker;
  j["seed"] = so.seed;
  j["input_scale"] = so.input_scale;
  j["network_scale"] = r.scale;
  j["max_input_pixels"] = so.max_input_pixels;
  j["upsampling"] = upsampleMethodName(so.upsampling);
  j["softargmin_window"] = model.meta().softargmin_window;
  j["width"] = size.width;
  j["height"] = size.height;
  j["total_ms"] = r.total_ms;
  j["ms_per_sample"] = r.ms_per_sample;
  j["mean_disparity_px"] = cv::mean(r.disparity)[0];
  j["mean_sigma_aleatoric_px"] = cv::mean(sa)[0];
  j["mean_sigma_epistemic_px"] = cv::mean(se)[0];
  return j;
}

// Adds the error of `disparity` against the ground truth `gt` (both px) to summary.json.
void addGtErrors(nlohmann::json& j, const cv::Mat& gt, const cv::Mat& disparity,
                 const std::string& gt_path, double gt_scale) {
  // Error against ground truth (px at the input resolution), over pixels with GT.
  double abs_sum = 0, n = 0, bad1 = 0, bad3 = 0;
  for (int y = 0; y < gt.rows; ++y)
    for (int x = 0; x < gt.cols; ++x) {
      const float g = gt.at<float>(y, x);
      if (!(g > 0.0f) || !std::isfinite(g)) continue;
      const double e = std::abs(disparity.at<float>(y, x) - g);
      abs_sum += e;
      bad1 += e > 1.0;
      bad3 += e > 3.0;
      ++n;
    }
  j["gt"] = gt_path;
  j["gt_scale"] = gt_scale;
  j["gt_pixels"] = n;
  j["mae_px"] = n > 0 ? abs_sum / n : 0.0;
  j["bad1_percent"] = n > 0 ? 100.0 * bad1 / n : 0.0;
  j["bad3_percent"] = n > 0 ? 100.0 * bad3 / n : 0.0;
}

// The one or two summary lines on stdout.
void printSummary(const nlohmann::json& j, const StereoEstimate& r, cv::Size size,
                  bool random_weights, const std::string& out_dir) {
  std::cout << "infer: " << size.width << "x" << size.height << ", T=" << r.samples << ", "
            << r.total_ms << " ms (" << r.ms_per_sample << " ms/sample), mean sigma_ale "
            << j["mean_sigma_aleatoric_px"].get<double>() << " px, sigma_epi "
            << j["mean_sigma_epistemic_px"].get<double>() << " px"
            << (random_weights ? "  [UNTRAINED random weights]" : "") << " -> " << out_dir << "\n";
  if (j.contains("mae_px"))
    std::cout << "infer: vs ground truth (" << j["gt_pixels"].get<double>() << " px): MAE "
              << j["mae_px"].get<double>() << " px, >1 px " << j["bad1_percent"].get<double>()
              << "%, >3 px " << j["bad3_percent"].get<double>() << "%\n";
}
}  // namespace

int main(int argc, char** argv) {
  return runToolMain("infer", argc, argv, usage, [&]() -> int {
    CliArgs a(argc, argv,
              unite({"--left", "--right", "--model", "--samples", "--seed", "--workers",
                     "--threads-per-worker", "--scale", "--out", "--gt", "--gt-scale",
                     "--memory-budget-gb", "--hints", "--uncertainty-mode", "--sampling",
                     "--propagation-correlation", "--propagation-variance-scale"},
                    unite(OutputFlags::names(), InferenceFlags::names())),
              {"--bf16-3d"});
    const InferConfig c = parseConfig(a);
    if (const auto w = requestBf16Conv3d(c.bf16_3d); !w.empty())
      std::cerr << "infer: warning: " << w << "\n";
    const cv::Mat left = readImage(c.left_path, "left"), right = readImage(c.right_path, "right");
    if (left.size() != right.size())
      throw InputError("left image '" + c.left_path + "' is " + std::to_string(left.cols) + "x" +
                       std::to_string(left.rows) + " but right image '" + c.right_path + "' is " +
                       std::to_string(right.cols) + "x" + std::to_string(right.rows));
    cv::Mat gt;
    std::string gt_path;
    if (a.has("--gt")) gt = readGt(a.str("--gt"), left.size(), c.gt_scale, gt_path);

    configureCpuRuntime();
    auto model = StereoModel::load(c.model_spec);
    model->setHintSource(c.hint_source);
    c.propagation.applyTo(*model);
    c.inference.applyTo(*model);
    c.output.applyTo(*model);
    const double scale = budgetScale(left.cols, left.rows, c.so.input_scale, c.so.max_input_pixels);
    checkInputSize(model->options(), left.size(), scale, c.so.num_workers, c.budget,
                   "left image '" + c.left_path + "'");
    StereoEstimator est(model, c.so);
    const StereoEstimate r = est.estimate(left, right);

    fs::create_directories(c.out_dir);
    const fs::path d(c.out_dir);
    const cv::Mat sa = sqrtOf(r.aleatoric_variance), se = sqrtOf(r.epistemic_variance);
    writeMaps(d, r, sa, se);
    nlohmann::json j = summaryJson(c, *model, r, left.size(), sa, se);
    if (!gt.empty()) addGtErrors(j, gt, r.disparity, gt_path, c.gt_scale);
    std::ofstream((d / "summary.json").string()) << j.dump(2) << "\n";
    printSummary(j, r, left.size(), model->meta().random_weights, c.out_dir);
    return 0;
  });
}
