#include "bayes_stereo/runtime/sgbm_padded.hpp"

#include <string>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

cv::Mat computeLeftPadded(cv::StereoSGBM& sgbm, const cv::Mat& left, const cv::Mat& right,
                          int pad) {
  if (pad < 0) throw ConfigError("SGBM left padding = " + std::to_string(pad) + ": must be >= 0");
  cv::Mat raw;
  if (pad == 0) {
    sgbm.compute(left, right, raw);
    return raw;
  }
  cv::Mat lp, rp, padded;
  cv::copyMakeBorder(left, lp, 0, 0, pad, 0, cv::BORDER_REPLICATE);
  cv::copyMakeBorder(right, rp, 0, 0, pad, 0, cv::BORDER_REPLICATE);
  sgbm.compute(lp, rp, padded);
  return padded(cv::Rect(pad, 0, left.cols, left.rows));
}

}  // namespace bayes_stereo::core
