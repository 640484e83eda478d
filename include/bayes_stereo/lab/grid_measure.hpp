#pragma once

#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief How strongly a map carries a regular grid of a 2 px or 4 px period: the power of the
/// high-passed map at that period over the median power of the neighbouring frequencies (1 = no
/// grid: the period is as strong as its neighbourhood). Each ratio is the row-averaged (for x) or
/// column-averaged (for y) periodogram of the map minus its Gaussian blur (sigma 4 px), each line
/// Hann-windowed, the map cropped to a multiple of 4 px from its top-left corner so both periods
/// fall on a frequency bin.
struct GridRatios {
  double x2 = 1.0, x4 = 1.0;  ///< along x, periods 2 px (the Nyquist bin) and 4 px
  double y2 = 1.0, y4 = 1.0;  ///< along y
  /// The largest of the four: the figure the tables report.
  double worst() const;
};

/// \brief The grid ratios of `map` (CV_32FC1, at least 32x32 px; non-finite values count as 0).
/// Throws InputError on another type or a smaller map.
GridRatios gridRatios(const cv::Mat& map);

/// \brief Pools the grid ratios of many maps (one per pair): the mean of each ratio. Not
/// thread-safe.
class GridAccumulator {
 public:
  void add(const GridRatios& r);
  /// The mean ratios; all 1 (no evidence of a grid) when nothing was added.
  GridRatios mean() const;
  int count() const { return n_; }

 private:
  GridRatios sum_{0.0, 0.0, 0.0, 0.0};
  int n_ = 0;
};

}  // namespace bayes_stereo::core
