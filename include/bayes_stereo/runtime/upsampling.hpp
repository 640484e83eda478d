#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace bayes_stereo::core {

/// \brief How a network-resolution estimate is brought to the input pair's resolution.
enum class UpsampleMethod {
  kBilinear,        ///< "bilinear": OpenCV's INTER_LINEAR weights
  kJointBilateral,  ///< "joint_bilateral": JBU (Kopf et al. 2007), guided by the full-size left
};
/// \brief "bilinear" or "joint_bilateral".
std::string upsampleMethodName(UpsampleMethod method);
/// \brief Inverse of upsampleMethodName(); throws ConfigError naming the unknown string.
UpsampleMethod parseUpsampleMethod(const std::string& name);

/// \brief Settings of the joint bilateral upsampler.
struct JointBilateralOptions {
  double sigma_space = 1.0;    ///< spatial Gaussian, px of the network's grid (> 0)
  double sigma_colour = 12.0;  ///< range Gaussian on the L1 colour difference, grey levels (> 0)
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief Maps of one estimate (CV_32FC1, one size): disparity (px), variances (px^2).
struct DisparityMaps {
  cv::Mat disparity, aleatoric_variance, epistemic_variance;
};

/// \brief Upsamples `coarse` to `full` and multiplies disparities by `factor` (variances by
/// factor^2): each output pixel is a convex mixture sum_k w_k of coarse pixels k, so its
/// disparity is sum w d and its predictive variance the mixture's, sum w (sigma^2 + d^2) -
/// (sum w d)^2. The spread term (sum w d^2 - (sum w d)^2, the disagreement of the mixed pixels)
/// goes to the aleatoric variance, the epistemic one is sum w sigma_e^2: the total is exactly the
/// mixture's for MC estimates too (the accumulated mean and variances are enough), and the
/// epistemic term is an upper bound of the variance of the T upsampled samples.
/// Output pixel x's centre lies at coarse position (x + 0.5) r - 0.5, r = `coarse_per_output`
/// (per axis; {0, 0}: the sizes' ratio). Weights: linear interpolation there (kBilinear, as
/// OpenCV's INTER_LINEAR), or (kJointBilateral) the 4x4 coarse neighbours weighted by a spatial
/// Gaussian (sigma_space coarse px) times a range Gaussian of the L1 difference between
/// `guide_full` at the pixel and `guide_coarse` at the neighbour (8-bit, 1, 3 or 4 channels of
/// one type, alpha ignored; the output and the coarse size; kJointBilateral only), each
/// neighbour's disparity extrapolated to the pixel along its minmod slope (the smaller of its
/// one-sided differences, 0 where they differ in sign; the one difference at a border), so a
/// slanted plane comes out exact whatever the colours weight, and a step is not extrapolated
/// across. Throws InputError on types, sizes or ratios that do not fit, ConfigError on bad `jbu`.
DisparityMaps upsampleMixture(const DisparityMaps& coarse, cv::Size full, double factor,
                              UpsampleMethod method, const cv::Mat& guide_full = cv::Mat(),
                              const cv::Mat& guide_coarse = cv::Mat(),
                              const JointBilateralOptions& jbu = JointBilateralOptions(),
                              cv::Point2d coarse_per_output = {0.0, 0.0});

/// \brief `map` (CV_32FC1) low-passed by the binomial [1, 4, 6, 4, 1] / 16 along x and y
/// (edges replicated): a local weighted mean (a variance stays a variance), zero response at
/// the grid's Nyquist period and a quarter at twice it. Throws InputError on another type.
cv::Mat binomialLowPass(const cv::Mat& map);

/// \brief The guide of a coarse grid of 1 / k of `image`: the mean of each k x k block (the
/// last blocks padded by replicating the border), ceil(rows / k) x ceil(cols / k) px; `image`
/// itself for k <= 1.
cv::Mat coarseGuide(const cv::Mat& image, int k);

/// \brief The scale a pair of `width` x `height` px gets before the network:
/// min(1, input_scale, sqrt(max_input_pixels / (width height))), the last term only when
/// max_input_pixels > 0 and the pair at input_scale exceeds it. The node's pixel budget rule,
/// shared with evaluate and infer.
double budgetScale(int width, int height, double input_scale, long long max_input_pixels);
/// The node's default pixel budget (its `max_input_pixels`; `evaluate --max-input-pixels` names
/// it): the MC T = 8 frame within 200 ms on the 2-core reference machine (docs/node.md).
constexpr int kDefaultMaxInputPixels = 130000;

/// \brief The size of a `size` pair scaled by `scale` as the estimator resizes it (each side
/// rounded, at least 1 px).
cv::Size scaledSize(cv::Size size, double scale);

}  // namespace bayes_stereo::core
