#include "bayes_stereo/runtime/sample_source.hpp"

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

void SampleSource::propagate(cv::Mat& /*disparity*/, cv::Mat& /*aleatoric*/,
                             cv::Mat& /*epistemic*/) const {
  throw ConfigError("uncertainty_mode = propagation: this sample source does not support it");
}

}  // namespace bayes_stereo::core
