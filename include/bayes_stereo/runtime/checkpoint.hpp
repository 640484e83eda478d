#pragma once

#include <optional>
#include <string>

#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {

/// \brief A network with the metadata it was saved with.
struct LoadedNetwork {
  GcNet net{nullptr};
  ModelOptions options;
  CheckpointMeta meta;
};

/// Upper bounds on what a checkpoint's metadata may describe (on top of ModelOptions::validate()):
/// every value that drives memory or load time is bounded before the network is built. The
/// paper preset (F=32, V=32, 8 blocks, D=192) and the fast one are far inside them; at the bounds
/// the network has ~10M weights (~80 MB with their posteriors).
constexpr int kMaxCheckpointDisparity = 1024;     ///< px at full resolution
constexpr int kMaxCheckpointFeatures = 128;       ///< F
constexpr int kMaxCheckpointVolumeFeatures = 64;  ///< V (the deepest 3D level has 4V)
constexpr int kMaxCheckpointResidualBlocks = 16;  ///< 2D residual blocks

/// \brief Throws ConfigError naming the field when `o` is invalid or beyond the bounds above.
void checkCheckpointBounds(const ModelOptions& o);

/// \brief Writes `net`'s parameters and buffers plus {options, meta} to `path` (LibTorch archive).
/// Throws ModelLoadError naming the file when it cannot be written.
void saveCheckpoint(const std::string& path, GcNet& net, const CheckpointMeta& meta);

/// \brief Reads a checkpoint; with `expected`, its options must equal it. The network is in eval
/// mode. Trusts nothing in the file: the metadata is bounded (checkCheckpointBounds) before the
/// network is built, and every parameter and buffer the architecture needs must be present as a
/// record of the same dtype and shape, backed by enough bytes, and finite (BN variances >= 0);
/// a record the architecture lacks is refused too. Values are copied into the network's own
/// tensors, so a record can never change a shape. Throws ModelLoadError naming the file, the
/// record and the problem.
LoadedNetwork loadCheckpoint(const std::string& path,
                             const std::optional<ModelOptions>& expected = {});

/// \brief Builds an untrained network from "random:<variant>:<preset>[:seed]".
LoadedNetwork randomNetwork(const std::string& spec);

/// \brief A model spec as the node and the tools take it: randomNetwork() for "random:...",
/// else loadCheckpoint(); with `expected`, the options must equal it (ModelLoadError).
LoadedNetwork loadNetwork(const std::string& spec,
                          const std::optional<ModelOptions>& expected = {});

}  // namespace bayes_stereo::core
