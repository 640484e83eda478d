#pragma once

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief True when winogradConv3x3 takes this conv: float CPU tensors, a 3x3 (2D) or 3x3x3 (3D)
/// kernel, stride 1, padding 1, dilation 1, output channels a multiple of 4, input width a
/// multiple of 4. Shapes only: convNd adds the no-gradient, AVX2 and fast-ops conditions.
bool winogradShapeOk(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                     int64_t padding, int64_t dilation);

/// \brief Stride-1, padding-1 3x3(x3) convolution, input [B,C,H,W] or [B,C,D,H,W], weight
/// [O,C,3,3(,3)], as Winograd's minimal filtering F(4,3) along x (Lavin & Gray, CVPR 2016): each
/// row of 4 outputs takes 6 multiplies per kernel row where the direct sum takes 12, so the
/// conv does half the multiply-adds, plus the input and output transforms. Needs AVX2 + FMA and
/// winogradShapeOk; no autograd. Each output is written by one thread with the same sum order,
/// so the result is the same for any thread count. Rounding differs from a direct sum by the
/// transforms' (~1e-6 relative; the tests bound it against torch::conv3d).
torch::Tensor winogradConv3x3(const torch::Tensor& input, const torch::Tensor& weight);

}  // namespace bayes_stereo::core
