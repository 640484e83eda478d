#pragma once

#include <opencv2/core.hpp>
#include <string>

namespace bayes_stereo::core {

/// \brief Where a guided (options().hints) model gets its disparity hints.
enum class HintSource {
  kNone,  ///< no hints: the hint channels are all invalid
  kSgbm,  ///< OpenCV SGBM's confident pixels (left-right check, uniqueness, speckle filter)
};

/// \brief "none" or "sgbm".
const char* hintSourceName(HintSource s);
/// \brief Inverse of hintSourceName(); throws ConfigError naming the unknown string.
HintSource parseHintSource(const std::string& name);

/// \brief Sparse, confident disparity hints for guided matching: OpenCV StereoSGBM (3-way,
/// 5x5 blocks) over [0, max_disparity) px, kept only where the left-right check agrees within
/// 1 px, the best match is 10% better than the second (uniqueness) and the pixel is not in a
/// small speckle. Both views are padded on the left by the search range (replicated columns),
/// so the leftmost columns get hints wherever their match is in view (OpenCV's SGBM leaves the
/// first max_disparity columns empty). left/right: CV_8UC1 or CV_8UC3 of one size. Returns
/// CV_32FC1 px at the input resolution, 0 where there is no hint. At 320x240 SGBM runs on a
/// 416x240 pair: ~1.3x the ~8 ms of the unpadded one, on one core.
/// Throws InputError on bad images, ConfigError on max_disparity outside [16, 1024].
cv::Mat computeSgbmHints(const cv::Mat& left, const cv::Mat& right, int max_disparity);

}  // namespace bayes_stereo::core
