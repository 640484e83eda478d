#pragma once

#include <cstdint>
#include <nlohmann/json_fwd.hpp>
#include <opencv2/core.hpp>
#include <vector>

namespace bayes_stereo::core {

/// \brief Disparity error statistics over a set of evaluated pixels (the paper's Table 1).
struct ErrorStats {
  long long pixels = 0;       ///< evaluated pixels (GT present, inside the mask, prediction valid)
  long long mask_pixels = 0;  ///< pixels in the evaluation mask, with or without a prediction
  double bad1 = 0.0;          ///< % of pixels with |d - gt| > 1 px
  double bad3 = 0.0;          ///< % of pixels with |d - gt| > 3 px
  double bad5 = 0.0;          ///< % of pixels with |d - gt| > 5 px
  double mae = 0.0;           ///< mean |d - gt| (px)
  double rmse = 0.0;          ///< sqrt(mean (d - gt)^2) (px)
  double mean_sigma_aleatoric = 0.0;  ///< mean sqrt(aleatoric variance) (px); 0 when not given
  double mean_sigma_epistemic = 0.0;  ///< mean sqrt(epistemic variance) (px); 0 when not given
  /// pixels / mask_pixels in [0, 1]: the share of the mask the method gave a disparity for.
  double density() const {
    return mask_pixels > 0 ? static_cast<double>(pixels) / mask_pixels : 0.0;
  }
};

/// \brief Pools per-pixel errors and sigmas of many pairs (pixel-weighted, not per-image means),
/// for the error table and for sparsification. Not thread-safe.
class ErrorAccumulator {
 public:
  /// Adds the pixels of one pair where `mask` (CV_8UC1, nonzero = evaluate) is set.
  /// `disparity`, `gt` (px) are CV_32FC1 of one size; `prediction_valid` (CV_8UC1, may be empty =
  /// all valid) marks where the method gave a disparity: other mask pixels count in mask_pixels
  /// only. `aleatoric_variance` / `epistemic_variance` (px^2, CV_32FC1) may be empty (sigma 0).
  /// Throws InputError on a type or size mismatch.
  void add(const cv::Mat& disparity, const cv::Mat& gt, const cv::Mat& mask,
           const cv::Mat& prediction_valid = cv::Mat(),
           const cv::Mat& aleatoric_variance = cv::Mat(),
           const cv::Mat& epistemic_variance = cv::Mat());
  /// Statistics over everything added so far (zeros when nothing was evaluated).
  ErrorStats stats() const;

  /// Per evaluated pixel, in add() order: |d - gt| (px).
  const std::vector<float>& absErrors() const { return abs_error_; }
  /// Per evaluated pixel: aleatoric sigma (px).
  const std::vector<float>& sigmaAleatoric() const { return sigma_aleatoric_; }
  /// Per evaluated pixel: epistemic sigma (px).
  const std::vector<float>& sigmaEpistemic() const { return sigma_epistemic_; }
  /// Per evaluated pixel: combined sigma sqrt(aleatoric + epistemic variance) (px).
  const std::vector<float>& sigmaCombined() const { return sigma_combined_; }
  long long maskPixels() const { return mask_pixels_; }

 private:
  std::vector<float> abs_error_, sigma_aleatoric_, sigma_epistemic_, sigma_combined_;
  long long mask_pixels_ = 0;
  double sq_sum_ = 0.0;  // sum of squared errors (px^2)
};

/// \brief Error metric a sparsification curve is computed for.
enum class SparsifyMetric {
  kBad3,  ///< fraction (0..1) of remaining pixels with error > 3 px
  kMae    ///< mean absolute error (px) of the remaining pixels
};

/// \brief A sparsification curve: the metric of the pixels kept after removing the most uncertain.
struct SparsificationCurve {
  std::vector<double> density;  ///< kept fraction, decreasing from 1 to 1 / steps
  std::vector<double> value;    ///< metric of the kept pixels at each density
  /// Area under value(density) over density in [0, 1] (trapezoid; the last step to density 0 is
  /// a rectangle at the smallest density's value). For kBad3 a fraction in [0, 1].
  double auc = 0.0;
};

/// \brief Sparsification by `sigma` (px): pixels are removed by decreasing sigma; ties are broken
/// in a seeded random order, so a constant sigma gives a random-order curve. `steps` >= 1 densities
/// 1, 1 - 1/steps, ..., 1/steps. Throws InputError when the vectors differ in length or are empty,
/// ConfigError when steps < 1.
SparsificationCurve sparsify(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                             SparsifyMetric metric, int steps = 100, std::uint64_t seed = 0);

/// \brief The oracle curve: pixels removed by decreasing true error (sigma = error).
SparsificationCurve oracleSparsify(const std::vector<float>& abs_error, SparsifyMetric metric,
                                   int steps = 100);

/// \brief Closed-form optimum AUC of the bad-pixel sparsification curve for an error rate
/// `eps` in [0, 1]: eps + (1 - eps) ln(1 - eps) (1 at eps = 1). Throws ConfigError outside [0, 1].
double optimalBadAuc(double eps);

/// \brief What sorting by `sigma` would reach if sigma were perfectly calibrated: the errors drawn
/// from the stated Laplace (variance sigma^2), so that pixel i exceeds `threshold` px with
/// probability p_i = e^{-sqrt 2 threshold / sigma_i} (0 where sigma is 0). Expected values, no
/// sampling: the curve of the mean p_i of the kept pixels (removed by decreasing sigma, same
/// densities and AUC rule as sparsify()), its expected error rate eps = mean p_i, and the ratio
/// AUC / optimalBadAuc(eps). A ratio well above 1 means sigma is too flat to separate the bad
/// pixels even where it is right on average. Throws InputError when `sigma` is empty,
/// ConfigError when steps < 1 or threshold <= 0.
struct ExpectedSparsification {
  SparsificationCurve curve;
  double eps = 0.0;    ///< expected > threshold rate (fraction)
  double ratio = 0.0;  ///< curve.auc / optimalBadAuc(eps); 0 when eps is 0
};
ExpectedSparsification calibratedSparsify(const std::vector<float>& sigma, double threshold = 3.0,
                                          int steps = 100);

/// \brief The > `threshold` px error rate (fraction) of the `density` (0, 1] share of pixels with
/// the lowest sigma (ties broken as in sparsify()). Throws InputError / ConfigError as sparsify().
double badRateAtDensity(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                        double density, double threshold = 3.0, std::uint64_t seed = 0);

/// \brief Floor (px) on sigma in the negative log-likelihood, so that a zero sigma (a deterministic
/// model's epistemic term) gives a large finite NLL instead of infinity.
constexpr double kNllSigmaFloor = 1e-2;

/// \brief Calibration of a sigma (px) against the absolute error under the stated predictive
/// distribution: a Laplace centred on the estimate with variance sigma^2 (scale b = sigma /
/// sqrt 2). Its +-1 sigma interval holds 1 - e^{-sqrt 2} = 75.7% of the mass, +-2 sigma
/// 1 - e^{-2 sqrt 2} = 94.1%.
struct CalibrationStats {
  long long pixels = 0;    ///< pixels evaluated
  double coverage1 = 0.0;  ///< fraction (0..1) with |e| <= sigma
  double coverage2 = 0.0;  ///< fraction with |e| <= 2 sigma
  double nominal1 = 0.0;   ///< laplaceCoverage(1) = 0.757
  double nominal2 = 0.0;   ///< laplaceCoverage(2) = 0.941
  double nll = 0.0;  ///< mean -ln p(e): ln(2b) + |e| / b, b = max(sigma, floor) / sqrt 2 (nats)
  /// Mean |observed - nominal| coverage over the reliability levels 0.05, 0.10, ..., 0.95.
  double mean_abs_coverage_error = 0.0;
};

/// \brief Observed vs nominal coverage of the central Laplace intervals (a reliability diagram).
struct ReliabilityCurve {
  std::vector<double> nominal;   ///< levels p (0..1)
  std::vector<double> observed;  ///< fraction with |e| <= laplaceHalfWidth(p) sigma
};

/// \brief The levels the reliability curve and the coverage fit use: 0.05, 0.10, ..., 0.95.
std::vector<double> reliabilityLevels();

/// \brief Calibration of `sigma` x `scale` (px) against `abs_error` (px), same length, non-empty.
/// Throws InputError on a length mismatch or no pixel, ConfigError when scale is not > 0.
CalibrationStats calibrationStats(const std::vector<float>& abs_error,
                                  const std::vector<float>& sigma, double scale = 1.0);

/// \brief `c` as the JSON object evaluate and calibrate write: coverage_1sigma, coverage_2sigma,
/// nominal_1sigma, nominal_2sigma (fractions 0..1), nll (nats), mean_abs_coverage_error.
nlohmann::json calibrationJson(const CalibrationStats& c);

/// \brief Reliability curve of `sigma` x `scale` at reliabilityLevels(). Throws as
/// calibrationStats().
ReliabilityCurve reliabilityCurve(const std::vector<float>& abs_error,
                                  const std::vector<float>& sigma, double scale = 1.0);

/// \brief How fitSigmaScale() chooses the factor.
enum class CalibrationObjective {
  kNll,      ///< maximum likelihood under the Laplace: c = mean(sqrt 2 |e| / max(sigma, floor))
  kCoverage  ///< minimises the mean |observed - nominal| coverage over reliabilityLevels()
};

/// \brief The factor c (> 0) on every sigma that best calibrates `sigma` for `abs_error` (px) by
/// `objective`. kCoverage searches log c on a grid of step 0.1% over [1e-3, 1e3] (pixels with
/// sigma 0 count as never covered). Throws as calibrationStats().
double fitSigmaScale(const std::vector<float>& abs_error, const std::vector<float>& sigma,
                     CalibrationObjective objective);

/// \brief StereoSGBM parameters as the evaluation uses them (the paper's baseline).
struct SgbmOptions {
  int num_disparities = 96;  ///< search range at the processing scale (px), multiple of 16
  int block_size = 5;        ///< matching block (px), odd
  double scale = 1.0;        ///< (0, 1]: the pair is resized by this before matching
  /// Pad both views on the left by num_disparities replicated columns first (as the network's
  /// hints do), so the leftmost columns get disparities too. false: OpenCV's SGBM as
  /// stereo_image_proc runs it, the first num_disparities columns invalid.
  bool pad_left = false;
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief One SGBM result at the input resolution.
struct SgbmResult {
  cv::Mat disparity;  ///< CV_32FC1 (px at the input resolution); 0 where invalid
  cv::Mat valid;      ///< CV_8UC1, 255 = SGBM gave a disparity (its raw output was >= 0)
  double ms = 0.0;    ///< wall time (ms) of resize + matching + conversion
};

/// \brief OpenCV StereoSGBM, MODE_SGBM_3WAY, P1 = 8*3*b^2, P2 = 32*3*b^2, on BGR (CV_8UC3) or grey
/// pairs of one size. The fixed-point output is divided by 16 and by the scale; negative = invalid.
/// Nearest-neighbour upsampling back to the input size. Throws InputError on bad images.
SgbmResult runSgbm(const cv::Mat& left, const cv::Mat& right, const SgbmOptions& options);

/// \brief Dense copy of `disparity` (CV_32FC1): each pixel where `valid` (CV_8UC1) is 0 takes the
/// value of the nearest valid pixel to its left in the row; pixels before a row's first valid one
/// take that first valid value; a row with no valid pixel becomes 0. Throws InputError on mismatch.
cv::Mat fillFromLeft(const cv::Mat& disparity, const cv::Mat& valid);

}  // namespace bayes_stereo::core
