#pragma once

#include <optional>
#include <string>

#include "bayes_stereo/core/gcnet.hpp"
#include "bayes_stereo/core/stereo_model.hpp"

namespace bayes_stereo::core {

/// \brief A network with the metadata it was saved with.
struct LoadedNetwork {
  GcNet net{nullptr};
  ModelOptions options;
  CheckpointMeta meta;
};

/// \brief Writes `net`'s parameters and buffers plus {options, meta} to `path` (LibTorch archive).
/// Throws ModelLoadError naming the file when it cannot be written.
void saveCheckpoint(const std::string& path, GcNet& net, const CheckpointMeta& meta);

/// \brief Reads a checkpoint; with `expected`, its options must equal it. The network is in eval
/// mode. Throws ModelLoadError naming the file and the problem.
LoadedNetwork loadCheckpoint(const std::string& path,
                             const std::optional<ModelOptions>& expected = {});

/// \brief Builds an untrained network from "random:<variant>:<preset>[:seed]".
LoadedNetwork randomNetwork(const std::string& spec);

/// \brief Converts an 8-bit image (mono, BGR, BGRA) to a normalised [1,3,H',W'] float tensor,
/// padded (edge replicate) at the bottom/right to multiples of `multiple`.
torch::Tensor imageToTensor(const cv::Mat& image, int64_t multiple);

}  // namespace bayes_stereo::core
