#pragma once

#include <cstdlib>
#include <string>

namespace bayes_stereo::core {

/// \brief Process-wide CPU runtime settings: allocator tuning against the per-forward page-fault
/// storm, and a single OpenBLAS thread (its own pool busy-waits beside LibTorch's). Idempotent.
/// Changes the whole process, so a library never calls it behind its host's back: the tools,
/// runTraining() and bayes_stereo_node call it, the nodelet only on opt-in (DEVELOPERS.md).
/// Returns true if it changed anything.
///
/// `single_arena`: every thread allocates from glibc's main arena (the tools and training: a
/// worker's activations over 64 MiB, the paper preset's, are never mmapped). A ROS process
/// passes false: there the callback and publisher threads' messages interleave with the workers'
/// activations in that one arena, and the node's RSS climbed frame after frame (soak, 400 frames
/// at 10 Hz: 372 -> 446 MiB with one arena, flat at 391 MiB with per-thread arenas; the fast
/// preset's activations stay below the 64 MiB per-arena heaps). Only the first call counts.
bool configureCpuRuntime(bool single_arena = true);

/// \brief Turns the 3D convolutions of this package into bfloat16 or back (setBf16Conv3dEnabled
/// in fast_ops.hpp, without LibTorch's headers: the ROS layer's `bf16_3d`). Process-wide for this
/// package's convolutions only; call it before the first forward. Returns what the CPU offers:
/// native bf16 (avx512_bf16); bf16 that oneDNN emulates (avx512bw/vl/dq: slower than float); or
/// none, and then the convolutions stay in float whatever was asked.
enum class Bf16Support { kNone, kEmulated, kNative };
Bf16Support configureBf16Conv3d(bool enabled);

/// \brief One log line for a bf16 request the CPU serves badly (kEmulated) or not at all (kNone);
/// empty for kNative.
std::string bf16Warning(Bf16Support support);

/// \brief configureBf16Conv3d(enabled), for a tool's --bf16-3d flag: the bf16Warning() to print
/// when bf16 was asked for and the CPU serves it badly or not at all; empty otherwise.
std::string requestBf16Conv3d(bool enabled);

/// \brief Which of this package's loops run here, and how OpenMP's idle threads wait, for a
/// startup log: "AVX-512 loops", "AVX2 loops" or "baseline loops" (fast_ops.hpp: avx512Active(),
/// hasAvx2Fma()), then "; OMP_WAIT_POLICY <value>" or "; OMP_WAIT_POLICY unset (spin, then sleep)"
/// (libgomp's default).
std::string cpuLoopsSummary();

/// \brief True when OMP_WAIT_POLICY is passive (any case): OpenMP threads waiting at a barrier
/// sleep instead of spinning, so another thread may use their core meanwhile (the launch files
/// set it for the node).
bool ompWaitIsPassive(const char* policy = std::getenv("OMP_WAIT_POLICY"));

}  // namespace bayes_stereo::core
