#pragma once

#include <string>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"

namespace bayes_stereo::core {

/// \brief Stochastic weight averaging (Izmailov et al., UAI 2018) of checkpoints of one run:
/// every floating-point parameter and buffer (weight means, posterior rho, BN weights and
/// running statistics) becomes the arithmetic mean of its values in `paths`; integer buffers
/// (BN step counters) are taken from the last checkpoint. All checkpoints must describe the same
/// architecture (loadCheckpoint with the first one's options). The metadata is the last one's,
/// with `steps` the largest and the averaged files named in `training`; sigma_scale is reset to
/// 1 (a post-hoc scale belongs to one set of weights: refit it with `calibrate`). Throws
/// ConfigError for an empty list, ModelLoadError naming the file for a bad or mismatched one.
LoadedNetwork averageCheckpoints(const std::vector<std::string>& paths);

}  // namespace bayes_stereo::core
