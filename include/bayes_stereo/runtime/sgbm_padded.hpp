#pragma once

#include <opencv2/calib3d.hpp>
#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief Runs `sgbm` on the pair padded on the left by `pad` replicated columns and returns
/// its raw CV_16S output cropped back to the input size (4 fractional bits, < 0 = invalid).
/// OpenCV's SGBM leaves the leftmost numDisparities columns without disparity; with
/// pad >= numDisparities the columns whose match is in view get one. Matches into the padding
/// are textureless there. pad = 0 runs SGBM on the pair as it is. left/right: one size and type,
/// as StereoSGBM::compute takes them. Throws what OpenCV throws (cv::Exception) and
/// ConfigError on a negative pad.
cv::Mat computeLeftPadded(cv::StereoSGBM& sgbm, const cv::Mat& left, const cv::Mat& right, int pad);

}  // namespace bayes_stereo::core
