#include "bayes_stereo/runtime/sgbm_fusion.hpp"

#include <cmath>
#include <opencv2/imgproc.hpp>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/hints.hpp"

namespace bayes_stereo::core {

namespace {

void requireField(bool ok, const std::string& field, double value, const char* rule) {
  if (!ok)
    throw ConfigError("SgbmFusionOptions." + field + " = " + std::to_string(value) + ": " + rule);
}

}  // namespace

void SgbmFusionOptions::validate() const {
  requireField(std::isfinite(measurement_variance) && measurement_variance > 0.0 &&
                   measurement_variance <= 100.0,
               "measurement_variance", measurement_variance, "must be in (0, 100] px^2");
  requireField(std::isfinite(gate) && gate > 0.0 && gate <= 10.0, "gate", gate,
               "must be in (0, 10] sigmas");
  requireField(std::isfinite(max_innovation) && max_innovation > 0.0 && max_innovation <= 64.0,
               "max_innovation", max_innovation, "must be in (0, 64] px");
}

SgbmFusionStats fuseCheckedDisparity(DisparityMaps& maps, const cv::Mat& measured,
                                     const SgbmFusionOptions& options) {
  options.validate();
  const cv::Size s = maps.disparity.size();
  const cv::Mat* all[] = {&maps.disparity, &maps.aleatoric_variance, &maps.epistemic_variance,
                          &measured};
  for (const cv::Mat* m : all)
    if (m->empty() || m->type() != CV_32FC1 || m->size() != s)
      throw InputError("fuseCheckedDisparity: expected four non-empty CV_32FC1 maps of one size");
  SgbmFusionStats stats;
  stats.pixels = static_cast<long long>(s.area());
  const float r = static_cast<float>(options.measurement_variance);
  const float gate2 = static_cast<float>(options.gate * options.gate);
  const float cap = static_cast<float>(options.max_innovation);
  for (int y = 0; y < s.height; ++y) {
    float* d = maps.disparity.ptr<float>(y);
    float* a = maps.aleatoric_variance.ptr<float>(y);
    float* e = maps.epistemic_variance.ptr<float>(y);
    const float* m = measured.ptr<float>(y);
    for (int x = 0; x < s.width; ++x) {
      if (!(m[x] > 0.0f) || !std::isfinite(m[x]) || !std::isfinite(d[x])) continue;
      const float v = a[x] + e[x];
      if (!(v >= 0.0f) || !std::isfinite(v)) continue;
      const float nu = m[x] - d[x];
      if (std::fabs(nu) > cap || nu * nu > gate2 * (v + r)) continue;
      const float k = v / (v + r);
      d[x] += k * nu;
      a[x] *= 1.0f - k;
      e[x] *= 1.0f - k;
      ++stats.fused;
    }
  }
  return stats;
}

cv::Mat checkedSgbmDisparity(const cv::Mat& left, const cv::Mat& right, int range) {
  if (left.empty() || right.empty() || left.depth() != CV_8U || left.type() != right.type() ||
      left.size() != right.size() ||
      (left.channels() != 1 && left.channels() != 3 && left.channels() != 4))
    throw InputError("checkedSgbmDisparity: need two 8-bit mono, BGR or BGRA images of one size");
  if (left.channels() != 4) return computeSgbmHints(left, right, range);
  cv::Mat l, r;
  cv::cvtColor(left, l, cv::COLOR_BGRA2BGR);
  cv::cvtColor(right, r, cv::COLOR_BGRA2BGR);
  return computeSgbmHints(l, r, range);
}

}  // namespace bayes_stereo::core
