#pragma once

// The convolutions of the network: each call goes to the fastest path that serves it (the
// direct loops, Winograd, oneDNN, LibTorch's reference), as the switches of cpu_features.hpp
// allow.

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief N-d convolution (input [B,C,H,W] or [B,C,D,H,W], weight [O,C,k...]), zero padding,
/// the same stride, padding and dilation along every axis. A bfloat16 input is accepted for 3D
/// convs when bf16Conv3dActive() (the output is float either way).
torch::Tensor convNd(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                     int64_t padding, int64_t dilation = 1);

/// \brief 3D transposed conv, kernel 3, stride 2, padding 1, output_padding 1 (output 2x input).
/// weight [C_in, C_out, 3, 3, 3] as torch's conv_transpose3d. The fast path is a 2x2x2 conv to
/// 8*C_out channels (one per output phase) followed by a 3D pixel shuffle.
torch::Tensor convTranspose3dS2(const torch::Tensor& input, const torch::Tensor& weight);

/// \brief convTranspose3dS2(input, weight).mean(2) for a weight [C_in, 1, 3, 3, 3] of one output
/// channel, without the volume: [B, 1, D, H, W] -> [B, 1, 2H, 2W]. The depth sum of a transposed
/// conv is a 2D transposed conv of the input's depth sum (kernel summed over depth), less what
/// depth tap 0 of input plane 0 would put at output plane -1. The aleatoric head's mean log
/// variance at inference: a quarter of the head's work.
torch::Tensor convTranspose3dS2DepthMean(const torch::Tensor& input, const torch::Tensor& weight);

/// \brief [B, C*8, D, H, W] -> [B, C, 2D, 2H, 2W]; channel c*8 + (a*4 + b*2 + e) goes to phase
/// (a, b, e) along (D, H, W).
torch::Tensor pixelShuffle3d(const torch::Tensor& input);

}  // namespace bayes_stereo::core
