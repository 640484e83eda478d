#pragma once
// The direct AVX2 (+ AVX-512F) loops behind convNd and convTranspose3dS2 (internal to the
// runtime library, not installed; conv_dispatch.cpp chooses between them and oneDNN).

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief True when directConv3dForward takes this convNd: a 3x3x3 conv, stride 1, padding 1,
/// of at most 8 output channels (a multiple of 4), float CPU tensors without gradient, AVX2 + FMA,
/// fast ops on and bf16 3D convs off.
bool directConv3d(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                  int64_t padding, int64_t dilation);
/// \brief convNd(input, weight, 1, 1) by the direct loop: input [B,C,D,H,W], weight [Co,C,3,3,3].
torch::Tensor directConv3dForward(const torch::Tensor& input, const torch::Tensor& weight);

/// \brief True when directConvTranspose3dForward takes this convTranspose3dS2: 1, 4 or 8 output
/// channels, rows of a multiple of 8, float CPU tensors without gradient, AVX2 + FMA.
bool directConvTranspose3d(const torch::Tensor& input, const torch::Tensor& weight);
/// \brief convTranspose3dS2(input, weight) by the direct loop over each output's real taps.
torch::Tensor directConvTranspose3dForward(const torch::Tensor& input, const torch::Tensor& weight);

}  // namespace bayes_stereo::core
