#include "bayes_stereo/runtime/image_convert.hpp"

#include <opencv2/imgproc.hpp>

namespace bayes_stereo::core {

cv::Mat toBgr(const cv::Mat& image) {
  cv::Mat bgr;
  if (image.channels() == 1)
    cv::cvtColor(image, bgr, cv::COLOR_GRAY2BGR);
  else if (image.channels() == 4)
    cv::cvtColor(image, bgr, cv::COLOR_BGRA2BGR);
  else
    bgr = image;
  return bgr;
}

}  // namespace bayes_stereo::core
