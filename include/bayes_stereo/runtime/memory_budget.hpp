#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>

#include "bayes_stereo/runtime/model_options.hpp"

namespace bayes_stereo::core {

/// \brief Estimated peak bytes of one forward of a network with options `o` on a WxH input (px,
/// after any input scaling; padded to o.sizeMultiple() as the network pads it).
///
/// Proportional to the cost volume: (D/s) levels x (H/s) x (W/s) voxels x (2F + V) channels,
/// with a factor calibrated on the fast preset (measured: ~0.78 GB per megapixel per forward).
/// An estimate for refusing inputs that cannot fit, not an exact figure.
double forwardBytes(const ModelOptions& o, int width, int height);

/// \brief Checks that a `input` pair scaled by `scale` fits the network: at least 16 px each way
/// after scaling, and `workers` concurrent forwards within `budget_bytes`. Throws InputError
/// naming `what`, the sizes, the estimate and the largest size at the same aspect that fits
/// (with the --scale that reaches it).
void checkInputSize(const ModelOptions& o, cv::Size input, double scale, int workers,
                    double budget_bytes, const std::string& what);

}  // namespace bayes_stereo::core
