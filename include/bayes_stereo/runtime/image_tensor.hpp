#pragma once

#include <torch/torch.h>

#include <cstdint>
#include <opencv2/core.hpp>

namespace bayes_stereo::core {

/// \brief Converts an 8-bit image (mono, BGR, BGRA) to a normalised [1,3,H',W'] float tensor,
/// padded (edge replicate) at the bottom/right to multiples of `multiple`.
torch::Tensor imageToTensor(const cv::Mat& image, int64_t multiple);

/// \brief CV_32FC1 hints (px, 0 = none) to a [1,1,H',W'] tensor, zero-padded at the bottom/right
/// to multiples of `multiple` (a copy).
torch::Tensor hintsToTensor(const cv::Mat& hints, int64_t multiple);

}  // namespace bayes_stereo::core
