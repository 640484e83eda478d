#pragma once

#include <opencv2/core.hpp>

#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {

/// \brief Settings of the fusion of the network's estimate with SGBM's checked disparities at
/// the input's own size (fuseCheckedDisparity()).
///
/// Under the pixel budget the network sees a fraction of the camera's pixels: its upsampled
/// disparity keeps the network's robustness but not the sub-pixel precision of the full-size
/// images. SGBM at full size has it where its left-right check holds. Each such pixel is a
/// measurement of the disparity with variance `measurement_variance`; where it passes a
/// validation gate it updates the network's Gaussian (a Kalman update), the rest keep the
/// network's estimate.
struct SgbmFusionOptions {
  bool enabled = false;
  /// px^2 at the input's size, (0, 100]. The defaults were chosen on the synthetic val split
  /// (docs/design.md, "Fusion with SGBM at the input's size").
  double measurement_variance = 1.0;
  /// The gate: |m - d| <= gate * sqrt(variance + measurement_variance), in sigmas, (0, 10]
  double gate = 3.0;
  double max_innovation = 6.0;  ///< px at the input's size: a larger |m - d| is refused, (0, 64]
  /// At the input's own size the fusion's SGBM is the guided network's hints' (the same map):
  /// the estimator takes it from the source instead of running it again. false: the fusion runs
  /// its own whatever the scale (what the start-up timing of its cost needs).
  bool reuse_prepared_sgbm = true;
  /// Throws ConfigError naming the field and the value.
  void validate() const;
};

/// \brief What one fusion did.
struct SgbmFusionStats {
  long long fused = 0;   ///< pixels updated by a measurement
  long long pixels = 0;  ///< pixels of the maps
};

/// \brief Updates `maps` (CV_32FC1, one size: disparity px, aleatoric and epistemic variance px^2)
/// in place with `measured` (CV_32FC1 px of that size, > 0 where a checked disparity exists).
/// Per pixel with m > 0, a finite disparity d and variance v = aleatoric + epistemic:
/// innovation nu = m - d; if |nu| <= max_innovation and nu^2 <= gate^2 (v + r), r =
/// measurement_variance, then with K = v / (v + r): d += K nu, and both variances are multiplied
/// by 1 - K (the posterior variance v r / (v + r), split as before). Other pixels are unchanged.
/// Throws InputError on maps that do not fit, ConfigError on bad options. Reentrant.
SgbmFusionStats fuseCheckedDisparity(DisparityMaps& maps, const cv::Mat& measured,
                                     const SgbmFusionOptions& options);

/// \brief SGBM's checked disparity of the pair at its own size over [0, range) px, as the hints
/// compute it (computeSgbmHints(): left-right check, uniqueness, speckle filter, left padding),
/// 0 where there is none. left/right: 8-bit mono, BGR or BGRA of one size (BGRA as BGR).
/// range in [16, 1024]. Throws InputError on bad images, ConfigError on the range.
cv::Mat checkedSgbmDisparity(const cv::Mat& left, const cv::Mat& right, int range);

}  // namespace bayes_stereo::core
