#pragma once

#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace bayes_stereo::core {

/// \brief A colour range that follows the data: each frame's [lo_percentile, hi_percentile] of the
/// valid values, smoothed over frames (exponential, weight `smoothing` on the past) so that the
/// colours do not flicker. The epistemic sigma of a trained model is ~0.05 px, far below any fixed
/// range that suits the aleatoric one; a percentile range keeps both panels readable.
///
/// Not thread-safe (the nodelet's worker thread owns its instances).
class RunningRange {
 public:
  /// Percentiles in [0, 100], lo < hi; `smoothing` in [0, 1).
  RunningRange(double lo_percentile, double hi_percentile, double smoothing = 0.7);

  /// Folds one frame in: `values` CV_32FC1, `valid` CV_8UC1 of the same size or empty. Non-finite
  /// and masked values are ignored; a frame without any valid value leaves the range unchanged.
  void update(const cv::Mat& values, const cv::Mat& valid);
  /// Current range; hi > lo always (a constant image gives [v, v + max(|v| 1e-3, 1e-6)]). Before
  /// the first valid frame: [0, 1].
  double lo() const { return lo_; }
  double hi() const { return hi_; }
  bool initialised() const { return initialised_; }

  /// The `percentile` (0..100) of the finite, valid values (sub-sampled to at most ~20,000 for
  /// speed); NaN when there are none.
  static double percentile(const cv::Mat& values, const cv::Mat& valid, double percentile);

 private:
  double lo_pct_, hi_pct_, smoothing_;
  double lo_ = 0.0, hi_ = 1.0;
  bool initialised_ = false;
};

/// \brief One bgr8 picture of the four panels a person reads first, in a 2x2 grid: `tiles`
/// (CV_8UC3, any sizes: each is resized to `tile_width` keeping its aspect) row by row, each with
/// its caption drawn on a dark band at the top. Four tiles give 2x2; fewer leave black cells.
cv::Mat mosaic2x2(const std::vector<cv::Mat>& tiles, const std::vector<std::string>& captions,
                  int tile_width);

}  // namespace bayes_stereo::core
