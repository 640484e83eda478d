#pragma once

#include <torch/torch.h>

#include <vector>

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
/// winogradShapeOk (throws c10::Error naming what is missing otherwise); no autograd. Each output
/// is written by one thread with the same sum order, so the result is the same for any thread
/// count. Rounding differs from a direct sum by the transforms' (~1e-6 relative; the tests bound it
/// against torch::conv3d).
torch::Tensor winogradConv3x3(const torch::Tensor& input, const torch::Tensor& weight);

/// \brief True when winogradConv5x5Stride2 takes this conv: float CPU [B,C,H,W], weight
/// [O,C,5,5], stride 2, padding 2, dilation 1, O a multiple of 4, H even and W a multiple of 8.
bool winograd5x5Stride2ShapeOk(const torch::Tensor& input, const torch::Tensor& weight,
                               int64_t stride, int64_t padding, int64_t dilation);

/// \brief A 5x5, stride-2, padding-2 2D conv (GC-Net's first layer) as a 3x3 stride-1 conv on
/// the input's 2x2 space-to-depth [B,4C,H/2,W/2] (channel 4c + 2p + q = pixel (2Y+p, 2X+q) of
/// channel c), its kernel the 5x5 one padded to 6x6 and split by phase, run by
/// winogradConv3x3: 108 multiply-adds a pixel's output channel where the direct conv has 75,
/// halved. The same conv up to rounding. Needs AVX2 + FMA and winograd5x5Stride2ShapeOk
/// (throws c10::Error otherwise).
torch::Tensor winogradConv5x5Stride2(const torch::Tensor& input, const torch::Tensor& weight);

/// \brief What a fused conv does with its result before storing it, per output channel o:
/// y = conv (+ add's value, written into `add` itself when defined), then y = scale[o] y +
/// shift[o] when scale is given (an eval BatchNorm), then max(y, 0) when relu. The same bits
/// as the separate ops (y.add_(conv), affineReluInPlace).
struct ConvEpilogue {
  torch::Tensor add;                          ///< contiguous float of the output's shape
  const std::vector<float>* scale = nullptr;  ///< [O]; with shift
  const std::vector<float>* shift = nullptr;  ///< [O]
  bool relu = false;
};

/// \brief True when convNd(input, weight, stride, padding, dilation) runs as winogradConv: a
/// winogradShapeOk (stride 1) or winograd5x5Stride2ShapeOk conv, no gradient recorded, fast ops
/// and Winograd enabled, AVX2 + FMA, no bf16.
bool winogradServes(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                    int64_t padding, int64_t dilation);

/// \brief winogradConv3x3 (stride 1) or winogradConv5x5Stride2 (stride 2) with an epilogue.
/// For convs winogradServes.
torch::Tensor winogradConv(const torch::Tensor& input, const torch::Tensor& weight, int64_t stride,
                           const ConvEpilogue& epilogue = {});

}  // namespace bayes_stereo::core
