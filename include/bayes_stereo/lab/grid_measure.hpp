#pragma once

#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief How strongly a map carries a regular grid of the network's strided stages: the power
/// of the high-passed map at a period of 2, 4 or 8 network px over the median power of the
/// neighbouring frequencies (1 = no grid: the period is as strong as its neighbourhood). 2 px is
/// the network input's Nyquist period, 4 px the head's (its stride-2 transposed conv's
/// checkerboard), 8 px the cost volume's. Each ratio is the row-averaged (for x) or
/// column-averaged (for y) periodogram of the map minus its Gaussian blur (sigma 4 px), each line
/// Hann-windowed, at frequency (line length) / period and at the frequencies 2..m bins away
/// (m = max(4, length / 32)). A period the line holds fewer than 8 times is not measured (1).
struct GridRatios {
  double x2 = 1.0, x4 = 1.0, x8 = 1.0;  ///< along x, periods 2, 4, 8 network px
  double y2 = 1.0, y4 = 1.0, y8 = 1.0;  ///< along y
  /// The largest of the six: the figure the tables report.
  double worst() const;
};

/// \brief The grid ratios of `map` (CV_32FC1, at least 32x32 px; non-finite values count as 0)
/// made from a network input of `period_scale` x its size (the pair's scale, in (0, 1]): the
/// periods are 2, 4 and 8 px / period_scale of the map. Throws InputError on another type, a
/// smaller map or a bad scale.
GridRatios gridRatios(const cv::Mat& map, double period_scale = 1.0);

/// \brief Pools the grid ratios of many maps (one per pair): the mean of each ratio. Not
/// thread-safe.
class GridAccumulator {
 public:
  void add(const GridRatios& r);
  /// The mean ratios; all 1 (no evidence of a grid) when nothing was added.
  GridRatios mean() const;
  int count() const { return n_; }

 private:
  GridRatios sum_{0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  int n_ = 0;
};

}  // namespace bayes_stereo::core
