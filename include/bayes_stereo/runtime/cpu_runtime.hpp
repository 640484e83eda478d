#pragma once

namespace bayes_stereo::core {

/// \brief Process-wide CPU runtime settings: allocator tuning against the per-forward page-fault
/// storm, and a single OpenBLAS thread (its own pool busy-waits beside LibTorch's). Idempotent.
/// Changes the whole process, so a library never calls it behind its host's back: the tools,
/// runTraining() and bayes_stereo_node call it, the nodelet only on opt-in (DEVELOPERS.md).
/// Returns true if it changed anything.
bool configureCpuRuntime();

}  // namespace bayes_stereo::core
