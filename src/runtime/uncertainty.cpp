#include "bayes_stereo/runtime/uncertainty.hpp"

#include <algorithm>
#include <cmath>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

double aleatoricVarianceFromLogScale(double s) { return 2.0 * std::exp(2.0 * s); }

void aleatoricVarianceFromLogScale(const cv::Mat& log_scale, cv::Mat& variance) {
  if (log_scale.type() != CV_32FC1)
    throw InputError("aleatoricVarianceFromLogScale: expected a CV_32FC1 log-scale map, got type " +
                     cv::typeToString(log_scale.type()));
  variance.create(log_scale.size(), CV_32FC1);
  for (int y = 0; y < log_scale.rows; ++y) {
    const float* s = log_scale.ptr<float>(y);
    float* v = variance.ptr<float>(y);
    for (int x = 0; x < log_scale.cols; ++x)
      v[x] = static_cast<float>(aleatoricVarianceFromLogScale(s[x]));
  }
}

double laplaceScaleFromVariance(double variance) {
  return std::sqrt(std::max(0.0, variance) / 2.0);
}

double laplaceCoverage(double k) { return k <= 0.0 ? 0.0 : -std::expm1(-std::sqrt(2.0) * k); }

double laplaceHalfWidth(double p) {
  if (!(p >= 0.0 && p < 1.0))
    throw ConfigError("coverage probability must be in [0, 1), got " + std::to_string(p));
  return -std::log1p(-p) / std::sqrt(2.0);
}

double depthSigmaFromDisparitySigma(double z, double fx, double baseline, double sigma_d) {
  return z * z / std::abs(fx * baseline) * sigma_d;
}

}  // namespace bayes_stereo::core
