#include "bayes_stereo/runtime/memory_budget.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {

namespace {
// Bytes per (level x voxel x channel) of the cost volume: fast preset (D=96, s=4, F=16, V=8),
// 1 megapixel: 24 levels x 62,500 voxels x 40 channels = 60 M, against ~0.78 GB measured.
constexpr double kBytesPerVolumeElement = 13.0;
constexpr int kMinScaledSide = 16;  // px

std::string gb(double bytes) {
  char buf[32];
  std::snprintf(buf, sizeof(buf), "%.2f GB", bytes / 1e9);
  return buf;
}
}  // namespace

double forwardBytes(const ModelOptions& o, int width, int height) {
  const double m = o.sizeMultiple();
  const double s = o.cost_volume_scale;
  const double w = std::ceil(std::max(width, 1) / m) * m / s;
  const double h = std::ceil(std::max(height, 1) / m) * m / s;
  const double levels = static_cast<double>(o.max_disparity) / s;
  return kBytesPerVolumeElement * levels * w * h * (2.0 * o.features + o.volume_features);
}

void checkInputSize(const ModelOptions& o, cv::Size input, double scale, int workers,
                    double budget_bytes, const std::string& what) {
  const int w = std::max(1, static_cast<int>(std::lround(input.width * scale)));
  const int h = std::max(1, static_cast<int>(std::lround(input.height * scale)));
  const std::string size = std::to_string(input.width) + "x" + std::to_string(input.height);
  const std::string scaled = scale != 1.0 ? " (" + std::to_string(w) + "x" + std::to_string(h) +
                                                " after --scale " + std::to_string(scale) + ")"
                                          : std::string();
  if (w < kMinScaledSide || h < kMinScaledSide)
    throw InputError(what + " is " + size + scaled + ": the network needs at least " +
                     std::to_string(kMinScaledSide) + " px each way");
  const double need = forwardBytes(o, w, h) * std::max(1, workers);
  if (need <= budget_bytes) return;
  // Memory grows with the pixel count: the side that fits shrinks with sqrt(budget / need).
  const double f = std::sqrt(budget_bytes / need) * 0.98;
  const int fw = static_cast<int>(w * f), fh = static_cast<int>(h * f);
  char hint[64];
  std::snprintf(hint, sizeof(hint), "%.4g", scale * f);
  throw InputError(what + " is " + size + scaled + ": " + std::to_string(std::max(1, workers)) +
                   " concurrent forward(s) need ~" + gb(need) + ", over the memory budget of " +
                   gb(budget_bytes) + "; at most ~" + std::to_string(fw) + "x" +
                   std::to_string(fh) + " fits (--scale " + hint +
                   ", fewer --workers, or a larger --memory-budget-gb)");
}

}  // namespace bayes_stereo::core
