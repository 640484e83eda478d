#pragma once
// What the direct loops of fast_ops.cpp, conv_dispatch.cpp and direct_conv.cpp share (internal
// to the runtime library, not installed).

#include <torch/torch.h>

#include "bayes_stereo/runtime/cpu_features.hpp"

namespace bayes_stereo::core {

// No autograd graph would be recorded: gradient mode off, or neither tensor requires one (a
// module's parameter under torch::NoGradGuard still says requires_grad).
inline bool noGradient(const torch::Tensor& input, const torch::Tensor& weight) {
  return !at::GradMode::is_enabled() || (!input.requires_grad() && !weight.requires_grad());
}

// Float CPU tensors without gradient, fast ops on: what every direct loop of the runtime needs
// (each adds its shapes, the AVX2 ones hasAvx2Fma()).
inline bool directEligible(const torch::Tensor& a, const torch::Tensor& b) {
  return a.scalar_type() == torch::kFloat && b.scalar_type() == torch::kFloat &&
         a.device().is_cpu() && b.device().is_cpu() && noGradient(a, b) && fastOpsEnabled();
}

// Runs kernel(in, out, begin, end) over planes [0, planes) of each batch element of the
// contiguous float `in` and `out`, the planes split across the intra-op threads (each output is
// written by one thread: the same sums for any thread count).
template <typename Kernel>
void forEachPlane(const torch::Tensor& in, const torch::Tensor& out, int64_t planes,
                  const Kernel& kernel) {
  for (int64_t bi = 0; bi < in.size(0); ++bi) {
    const float* i = in[bi].data_ptr<float>();
    float* o = out[bi].data_ptr<float>();
    at::parallel_for(0, planes, 1, [&](int64_t begin, int64_t end) { kernel(i, o, begin, end); });
  }
}

// Per output phase p along one axis, which of the 3 transposed-conv taps lands on input offset
// 0 and 1 (-1 = none). Derived from o = 2 i - 1 + k: even o = 2m takes k=1 at i=m; odd o = 2m+1
// takes k=2 at i=m and k=0 at i=m+1.
inline constexpr int kPhaseTap[2][2] = {{1, -1}, {2, 0}};

}  // namespace bayes_stereo::core
