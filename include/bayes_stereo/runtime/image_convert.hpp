#pragma once

#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief An 8-bit mono (CV_8UC1) or BGRA (CV_8UC4) image as BGR (CV_8UC3, a new matrix); any
/// other image is returned as it is (shared, not copied). Thread-safe.
cv::Mat toBgr(const cv::Mat& image);

}  // namespace bayes_stereo::core
