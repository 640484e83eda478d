#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace bayes_stereo::core {

/// \brief Maps a CV_32FC1 map to BGR (CV_8UC3) with a perceptual colour map over [lo, hi].
/// Non-finite pixels are drawn black. lo >= hi: the range is taken from the finite values.
cv::Mat colorize(const cv::Mat& values, double lo, double hi);

/// \brief colorize() plus a vertical colour bar at the right with tick labels in `unit`.
cv::Mat colorizeWithBar(const cv::Mat& values, double lo, double hi, const std::string& unit);

/// \brief Robust display range: [0, the `percentile` (0..100) of the finite values].
double upperPercentile(const cv::Mat& values, double percentile);

}  // namespace bayes_stereo::core
