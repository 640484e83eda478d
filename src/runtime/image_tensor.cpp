#include "bayes_stereo/runtime/image_tensor.hpp"

#include <opencv2/imgproc.hpp>

#include "bayes_stereo/runtime/image_convert.hpp"

namespace bayes_stereo::core {

torch::Tensor imageToTensor(const cv::Mat& image, int64_t multiple) {
  const cv::Mat bgr = toBgr(image);
  cv::Mat f;
  bgr.convertTo(f, CV_32FC3, 1.0 / 255.0);
  // Per-channel standardisation: robust to exposure differences between rigs.
  cv::Scalar mean, stddev;
  cv::meanStdDev(f, mean, stddev);
  for (int c = 0; c < 3; ++c) stddev[c] = std::max(stddev[c], 1e-2);
  cv::subtract(f, mean, f);
  cv::divide(f, stddev, f);
  const int ph = static_cast<int>((multiple - f.rows % multiple) % multiple);
  const int pw = static_cast<int>((multiple - f.cols % multiple) % multiple);
  if (ph || pw) cv::copyMakeBorder(f, f, 0, ph, 0, pw, cv::BORDER_REPLICATE);
  return torch::from_blob(f.data, {f.rows, f.cols, 3}, torch::kFloat)
      .permute({2, 0, 1})
      .unsqueeze(0)
      .contiguous();
}

torch::Tensor hintsToTensor(const cv::Mat& hints, int64_t multiple) {
  TORCH_CHECK(hints.type() == CV_32FC1, "hintsToTensor: hints must be CV_32FC1");
  const int ph = static_cast<int>((multiple - hints.rows % multiple) % multiple);
  const int pw = static_cast<int>((multiple - hints.cols % multiple) % multiple);
  cv::Mat h = hints;
  if (ph || pw) cv::copyMakeBorder(hints, h, 0, ph, 0, pw, cv::BORDER_CONSTANT, 0.0);
  if (!h.isContinuous()) h = h.clone();
  return torch::from_blob(h.data, {1, 1, h.rows, h.cols}, torch::kFloat).clone();
}

}  // namespace bayes_stereo::core
