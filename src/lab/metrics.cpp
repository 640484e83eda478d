#include "bayes_stereo/lab/metrics.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <random>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/sgbm_padded.hpp"
#include "bayes_stereo/runtime/timing.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"

namespace bayes_stereo::core {

namespace {
std::string sizeText(const cv::Mat& m) {
  return std::to_string(m.cols) + "x" + std::to_string(m.rows);
}

void requireFloatMap(const cv::Mat& m, const cv::Size& size, const char* what) {
  if (m.type() != CV_32FC1 || m.size() != size)
    throw InputError(std::string(what) + " must be CV_32FC1 of " + std::to_string(size.width) +
                     "x" + std::to_string(size.height) + ", got " + sizeText(m) + " of type " +
                     std::to_string(m.type()));
}

void requireMask(const cv::Mat& m, const cv::Size& size, const char* what) {
  if (m.type() != CV_8UC1 || m.size() != size)
    throw InputError(std::string(what) + " must be CV_8UC1 of " + std::to_string(size.width) + "x" +
                     std::to_string(size.height) + ", got " + sizeText(m) + " of type " +
                     std::to_string(m.type()));
}

void checkPair(const std::vector<float>& abs_error, const std::vector<float>& sigma) {
  if (abs_error.empty()) throw InputError("sparsification needs at least one pixel, got none");
  if (abs_error.size() != sigma.size())
    throw InputError("sparsification: " + std::to_string(abs_error.size()) + " errors but " +
                     std::to_string(sigma.size()) + " sigmas");
}

// Pixel indices from least to most certain-to-be-removed: increasing key, ties in a seeded random
// order (a shuffle before a stable sort), so that equal sigmas never fall back to raster order.
std::vector<size_t> keepOrder(const std::vector<float>& key, std::uint64_t seed) {
  std::vector<size_t> idx(key.size());
  std::iota(idx.begin(), idx.end(), size_t{0});
  std::mt19937_64 rng(seed);
  std::shuffle(idx.begin(), idx.end(), rng);
  std::stable_sort(idx.begin(), idx.end(), [&](size_t a, size_t b) { return key[a] < key[b]; });
  return idx;
}

void checkSteps(int steps) {
  if (steps < 1)
    throw ConfigError("sparsification steps must be >= 1, got " + std::to_string(steps));
}

// The curve of prefix sums: prefix[k] = metric sum of the k most certain pixels.
SparsificationCurve curveFromPrefix(const std::vector<double>& prefix, int steps) {
  const size_t n = prefix.size() - 1;
  SparsificationCurve c;
  for (int i = 0; i < steps; ++i) {
    const double d = 1.0 - static_cast<double>(i) / steps;
    const size_t k = std::max<size_t>(1, static_cast<size_t>(std::llround(d * n)));
    c.density.push_back(d);
    c.value.push_back(prefix[k] / static_cast<double>(k));
  }
  double auc = 0.0;
  for (size_t i = 0; i + 1 < c.density.size(); ++i)
    auc += 0.5 * (c.value[i] + c.value[i + 1]) * (c.density[i] - c.density[i + 1]);
  auc += c.value.back() * c.density.back();
  c.auc = auc;
  return c;
}

SparsificationCurve curveFromOrder(const std::vector<float>& abs_error,
                                   const std::vector<size_t>& order, SparsifyMetric metric,
                                   int steps) {
  checkSteps(steps);
  const size_t n = order.size();
  std::vector<double> prefix(n + 1, 0.0);
  for (size_t k = 0; k < n; ++k) {
    const float e = abs_error[order[k]];
    prefix[k + 1] = prefix[k] + (metric == SparsifyMetric::kBad3 ? (e > 3.0f ? 1.0 : 0.0) : e);
  }
  return curveFromPrefix(prefix, steps);
}
}  // namespace

void ErrorAccumulator::add(const cv::Mat& disparity, const cv::Mat& gt, const cv::Mat& mask,
                           const cv::Mat& prediction_valid, const cv::Mat& aleatoric_variance,
                           const cv::Mat& epistemic_variance) {
  const cv::Size size = gt.size();
  requireFloatMap(gt, size, "ground truth");
  requireFloatMap(disparity, size, "disparity");
  requireMask(mask, size, "evaluation mask");
  if (!prediction_valid.empty()) requireMask(prediction_valid, size, "prediction validity");
  if (!aleatoric_variance.empty()) requireFloatMap(aleatoric_variance, size, "aleatoric variance");
  if (!epistemic_variance.empty()) requireFloatMap(epistemic_variance, size, "epistemic variance");
  for (int y = 0; y < size.height; ++y) {
    const float* d = disparity.ptr<float>(y);
    const float* g = gt.ptr<float>(y);
    const uchar* m = mask.ptr<uchar>(y);
    const uchar* pv = prediction_valid.empty() ? nullptr : prediction_valid.ptr<uchar>(y);
    const float* va = aleatoric_variance.empty() ? nullptr : aleatoric_variance.ptr<float>(y);
    const float* ve = epistemic_variance.empty() ? nullptr : epistemic_variance.ptr<float>(y);
    for (int x = 0; x < size.width; ++x) {
      if (!m[x]) continue;
      ++mask_pixels_;
      if ((pv && !pv[x]) || !std::isfinite(d[x])) continue;
      const double e = static_cast<double>(d[x]) - g[x];
      const float a = va ? std::max(0.0f, va[x]) : 0.0f;
      const float p = ve ? std::max(0.0f, ve[x]) : 0.0f;
      abs_error_.push_back(static_cast<float>(std::abs(e)));
      sigma_aleatoric_.push_back(std::sqrt(a));
      sigma_epistemic_.push_back(std::sqrt(p));
      sigma_combined_.push_back(std::sqrt(a + p));
      sq_sum_ += e * e;
    }
  }
}

ErrorStats ErrorAccumulator::stats() const {
  ErrorStats s;
  s.pixels = static_cast<long long>(abs_error_.size());
  s.mask_pixels = mask_pixels_;
  if (s.pixels == 0) return s;
  double b1 = 0, b3 = 0, b5 = 0, abs_sum = 0, sa = 0, se = 0;
  for (size_t i = 0; i < abs_error_.size(); ++i) {
    const float e = abs_error_[i];
    b1 += e > 1.0f;
    b3 += e > 3.0f;
    b5 += e > 5.0f;
    abs_sum += e;
    sa += sigma_aleatoric_[i];
    se += sigma_epistemic_[i];
  }
  const double n = static_cast<double>(s.pixels);
  s.bad1 = 100.0 * b1 / n;
  s.bad3 = 100.0 * b3 / n;
  s.bad5 = 100.0 * b5 / n;
  s.mae = abs_sum / n;
  s.rmse = std::sqrt(sq_sum_ / n);
  s.mean_sigma_aleatoric = sa / n;
  s.mean_sigma_epistemic = se / n;
  return s;
}

SparsificationCurve sparsify(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                             SparsifyMetric metric, int steps, std::uint64_t seed) {
  checkPair(abs_error, sigma);
  return curveFromOrder(abs_error, keepOrder(sigma, seed), metric, steps);
}

SparsificationCurve oracleSparsify(const std::vector<float>& abs_error, SparsifyMetric metric,
                                   int steps) {
  checkPair(abs_error, abs_error);
  return curveFromOrder(abs_error, keepOrder(abs_error, 0), metric, steps);
}

double optimalBadAuc(double eps) {
  if (!(eps >= 0.0 && eps <= 1.0))
    throw ConfigError("error rate eps must be in [0, 1], got " + std::to_string(eps));
  if (eps >= 1.0) return 1.0;
  return eps + (1.0 - eps) * std::log1p(-eps);
}

ExpectedSparsification calibratedSparsify(const std::vector<float>& sigma, double threshold,
                                          int steps) {
  if (sigma.empty()) throw InputError("sparsification needs at least one pixel, got none");
  checkSteps(steps);
  if (!(std::isfinite(threshold) && threshold > 0.0))
    throw ConfigError("error threshold must be finite and > 0 px, got " +
                      std::to_string(threshold));
  // p_i = e^{-sqrt 2 t / sigma_i} increases with sigma (1 at +inf, 0 at 0 or NaN), so the
  // kept order (increasing sigma) is increasing p: sort the probabilities themselves. Ties in
  // sigma are ties in p, so no seeded tie order is needed.
  const double k = std::sqrt(2.0) * threshold;
  std::vector<double> p(sigma.size());
  for (size_t i = 0; i < p.size(); ++i) p[i] = sigma[i] > 0.0f ? std::exp(-k / sigma[i]) : 0.0;
  std::sort(p.begin(), p.end());
  const size_t n = p.size();
  std::vector<double> prefix(n + 1, 0.0);
  for (size_t i = 0; i < n; ++i) prefix[i + 1] = prefix[i] + p[i];
  ExpectedSparsification out;
  out.curve = curveFromPrefix(prefix, steps);
  out.eps = prefix[n] / static_cast<double>(n);
  const double opt = optimalBadAuc(std::min(1.0, out.eps));
  out.ratio = opt > 0.0 ? out.curve.auc / opt : 0.0;
  return out;
}

double badRateAtDensity(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                        double density, double threshold, std::uint64_t seed) {
  checkPair(abs_error, sigma);
  if (!(density > 0.0 && density <= 1.0))
    throw ConfigError("density must be in (0, 1], got " + std::to_string(density));
  const std::vector<size_t> order = keepOrder(sigma, seed);
  const size_t k = std::max<size_t>(1, static_cast<size_t>(std::llround(density * order.size())));
  size_t bad = 0;
  for (size_t i = 0; i < k; ++i) bad += abs_error[order[i]] > threshold;
  return static_cast<double>(bad) / static_cast<double>(k);
}

namespace {
void checkCalibration(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                      double scale) {
  if (abs_error.empty()) throw InputError("calibration needs at least one pixel, got none");
  if (abs_error.size() != sigma.size())
    throw InputError("calibration: " + std::to_string(abs_error.size()) + " errors but " +
                     std::to_string(sigma.size()) + " sigmas");
  if (!(std::isfinite(scale) && scale > 0.0))
    throw ConfigError("calibration sigma scale must be finite and > 0, got " +
                      std::to_string(scale));
}

// Sorted |e| / sigma (infinity where sigma is 0: never covered) for coverage at any width.
std::vector<double> sortedRatios(const std::vector<float>& abs_error,
                                 const std::vector<float>& sigma) {
  std::vector<double> q(abs_error.size());
  for (size_t i = 0; i < q.size(); ++i)
    q[i] = sigma[i] > 0.0f ? static_cast<double>(abs_error[i]) / sigma[i]
                           : (abs_error[i] > 0.0f ? std::numeric_limits<double>::infinity() : 0.0);
  std::sort(q.begin(), q.end());
  return q;
}

// Fraction of sorted ratios <= k (|e| <= k sigma).
double coveredFraction(const std::vector<double>& sorted_q, double k) {
  return static_cast<double>(std::upper_bound(sorted_q.begin(), sorted_q.end(), k) -
                             sorted_q.begin()) /
         static_cast<double>(sorted_q.size());
}

double meanCoverageError(const std::vector<double>& sorted_q, double scale) {
  const auto levels = reliabilityLevels();
  double sum = 0.0;
  for (double p : levels)
    sum += std::abs(coveredFraction(sorted_q, laplaceHalfWidth(p) * scale) - p);
  return sum / static_cast<double>(levels.size());
}
}  // namespace

std::vector<double> reliabilityLevels() {
  std::vector<double> v;
  for (int i = 1; i <= 19; ++i) v.push_back(0.05 * i);
  return v;
}

CalibrationStats calibrationStats(const std::vector<float>& abs_error,
                                  const std::vector<float>& sigma, double scale) {
  checkCalibration(abs_error, sigma, scale);
  CalibrationStats c;
  c.pixels = static_cast<long long>(abs_error.size());
  c.nominal1 = laplaceCoverage(1.0);
  c.nominal2 = laplaceCoverage(2.0);
  double in1 = 0, in2 = 0, nll = 0;
  for (size_t i = 0; i < abs_error.size(); ++i) {
    const double e = abs_error[i], sg = scale * sigma[i];
    in1 += e <= sg;
    in2 += e <= 2.0 * sg;
    const double b = std::max(sg, kNllSigmaFloor) / std::sqrt(2.0);
    nll += std::log(2.0 * b) + e / b;
  }
  const double n = static_cast<double>(c.pixels);
  c.coverage1 = in1 / n;
  c.coverage2 = in2 / n;
  c.nll = nll / n;
  c.mean_abs_coverage_error = meanCoverageError(sortedRatios(abs_error, sigma), scale);
  return c;
}

nlohmann::json calibrationJson(const CalibrationStats& c) {
  return {{"coverage_1sigma", c.coverage1},
          {"coverage_2sigma", c.coverage2},
          {"nominal_1sigma", c.nominal1},
          {"nominal_2sigma", c.nominal2},
          {"nll", c.nll},
          {"mean_abs_coverage_error", c.mean_abs_coverage_error}};
}

ReliabilityCurve reliabilityCurve(const std::vector<float>& abs_error,
                                  const std::vector<float>& sigma, double scale) {
  checkCalibration(abs_error, sigma, scale);
  const auto q = sortedRatios(abs_error, sigma);
  ReliabilityCurve r;
  for (double p : reliabilityLevels()) {
    r.nominal.push_back(p);
    r.observed.push_back(coveredFraction(q, laplaceHalfWidth(p) * scale));
  }
  return r;
}

double fitSigmaScale(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                     CalibrationObjective objective) {
  checkCalibration(abs_error, sigma, 1.0);
  if (objective == CalibrationObjective::kNll) {
    // d/dc of mean[ln(2 c s / sqrt 2) + sqrt 2 |e| / (c s)] = 0 at c = mean(sqrt 2 |e| / s).
    double sum = 0.0;
    for (size_t i = 0; i < abs_error.size(); ++i)
      sum += std::sqrt(2.0) * abs_error[i] / std::max<double>(sigma[i], kNllSigmaFloor);
    const double c = sum / static_cast<double>(abs_error.size());
    return c > 0.0 ? c : 1.0;  // all errors 0: nothing to scale
  }
  const auto q = sortedRatios(abs_error, sigma);
  double best_c = 1.0, best = std::numeric_limits<double>::infinity();
  const double lo = std::log(1e-3), hi = std::log(1e3), step = std::log1p(1e-3);
  for (double lc = lo; lc <= hi; lc += step) {
    const double err = meanCoverageError(q, std::exp(lc));
    if (err < best) best = err, best_c = std::exp(lc);
  }
  return best_c;
}

void SgbmOptions::validate() const {
  if (num_disparities < 16 || num_disparities % 16 != 0)
    throw ConfigError("SgbmOptions.num_disparities must be a positive multiple of 16, got " +
                      std::to_string(num_disparities));
  if (block_size < 1 || block_size % 2 == 0)
    throw ConfigError("SgbmOptions.block_size must be odd and >= 1, got " +
                      std::to_string(block_size));
  if (!(scale > 0.0 && scale <= 1.0))
    throw ConfigError("SgbmOptions.scale must be in (0, 1], got " + std::to_string(scale));
}

SgbmResult runSgbm(const cv::Mat& left, const cv::Mat& right, const SgbmOptions& options) {
  options.validate();
  if (left.empty() || right.empty() || left.size() != right.size() || left.type() != right.type() ||
      (left.type() != CV_8UC3 && left.type() != CV_8UC1))
    throw InputError("SGBM needs two non-empty CV_8UC3 or CV_8UC1 images of one size, got " +
                     sizeText(left) + " and " + sizeText(right));
  const auto t0 = std::chrono::steady_clock::now();
  cv::Mat l = left, r = right;
  if (options.scale != 1.0) {
    cv::resize(left, l, cv::Size(), options.scale, options.scale, cv::INTER_AREA);
    cv::resize(right, r, l.size(), 0, 0, cv::INTER_AREA);
  }
  const int b = options.block_size;
  auto sgbm = cv::StereoSGBM::create(0, options.num_disparities, b, 8 * 3 * b * b, 32 * 3 * b * b,
                                     0, 0, 0, 0, 0, cv::StereoSGBM::MODE_SGBM_3WAY);
  // CV_16S, 4 fractional bits; negative = invalid
  const cv::Mat raw =
      computeLeftPadded(*sgbm, l, r, options.pad_left ? options.num_disparities : 0);
  cv::Mat disp(raw.size(), CV_32FC1), valid(raw.size(), CV_8UC1);
  const float k = static_cast<float>(1.0 / (16.0 * options.scale));
  for (int y = 0; y < raw.rows; ++y)
    for (int x = 0; x < raw.cols; ++x) {
      const short v = raw.at<short>(y, x);
      valid.at<uchar>(y, x) = v >= 0 ? 255 : 0;
      disp.at<float>(y, x) = v >= 0 ? v * k : 0.0f;
    }
  SgbmResult out;
  if (disp.size() != left.size()) {
    cv::resize(disp, out.disparity, left.size(), 0, 0, cv::INTER_NEAREST);
    cv::resize(valid, out.valid, left.size(), 0, 0, cv::INTER_NEAREST);
  } else {
    out.disparity = disp;
    out.valid = valid;
  }
  out.ms = msSince(t0);
  return out;
}

cv::Mat fillFromLeft(const cv::Mat& disparity, const cv::Mat& valid) {
  requireFloatMap(disparity, disparity.size(), "disparity");
  requireMask(valid, disparity.size(), "validity mask");
  cv::Mat out = disparity.clone();
  for (int y = 0; y < out.rows; ++y) {
    float* d = out.ptr<float>(y);
    const uchar* v = valid.ptr<uchar>(y);
    int first = -1;
    for (int x = 0; x < out.cols && first < 0; ++x)
      if (v[x]) first = x;
    if (first < 0) {
      std::fill(d, d + out.cols, 0.0f);
      continue;
    }
    float last = d[first];
    for (int x = 0; x < out.cols; ++x) {
      if (v[x])
        last = d[x];
      else
        d[x] = last;
    }
  }
  return out;
}

}  // namespace bayes_stereo::core
