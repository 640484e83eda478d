#pragma once

#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core {

/// \brief Copies the parameters and buffers of `from` into `to` by name (a warm start for
/// fine-tuning with changed options). A tensor whose shape differs only in dimension 1 (input
/// channels, e.g. the hint channels added to the cost volume) is copied into its leading
/// channels; the new channels' weight means are zeroed, so `to` computes what `from` did. A
/// refinement `to` has and `from` lacks (tensors under "refine.") keeps its fresh initialisation,
/// which passes the disparity through unchanged. Returns the number of tensors copied; throws
/// ModelLoadError on any other mismatch.
int warmStart(GcNet& to, const GcNet& from);

}  // namespace bayes_stereo::core
