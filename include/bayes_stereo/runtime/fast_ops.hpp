#pragma once

#include <torch/torch.h>

#include <utility>
#include <vector>

namespace bayes_stereo::core {

/// \brief Routes convolutions through oneDNN (at::mkldnn_convolution, with autograd) on CPU.
///
/// LibTorch 1.13 sends few batch-1 3D convs to oneDNN and has none for transposed convs; its
/// native fallback is 6-10x slower here. Disabled: plain at::convolution (the reference).
/// Process-wide; default enabled. Not meant to be flipped while a forward runs.
void setFastOpsEnabled(bool enabled);
bool fastOpsEnabled();

/// \brief Runs the oneDNN 3D convolutions (convNd on 5-D input, convTranspose3dS2) in bfloat16
/// (inputs and weights rounded to bf16, accumulation and output in float). Process-wide; default
/// disabled (docs/benchmarks.md has its speed and accuracy). Not meant to be flipped while a
/// forward runs. No effect without oneDNN (setFastOpsEnabled(false)).
void setBf16Conv3dEnabled(bool enabled);
bool bf16Conv3dEnabled();
/// \brief True when this CPU can run oneDNN's bf16 convolutions at all (avx512bw, avx512vl and
/// avx512dq, LibTorch 1.13's check); native bf16 arithmetic (avx512_bf16) is faster still.
bool bf16Conv3dSupported();
/// \brief True when CPU 3D convs will actually run in bf16: enabled, oneDNN on and available,
/// and bf16Conv3dSupported(). Otherwise they run in float, whatever setBf16Conv3dEnabled said.
/// A bf16 input to such a conv is then taken as it is (no second rounding).
bool bf16Conv3dActive();

/// \brief Runs convNd's stride-1 3x3(x3) convs of a multiple of 4 output channels on rows of a
/// multiple of 4 as winogradConv3x3 (F(4,3) along x: half the multiply-adds) where the direct
/// paths would take them, no gradient and AVX2 + FMA. Process-wide; default enabled. Not meant
/// to be flipped while a forward runs. Off: oneDNN or the direct loop, as before.
void setWinogradEnabled(bool enabled);
bool winogradEnabled();

/// \brief True when this CPU runs the direct AVX2 + FMA loops (fast_ops.cpp, volume_conv.cpp),
/// compiled for it whatever the baseline.
bool hasAvx2Fma();

/// \brief Runs the widest of those loops 16 floats at a time with AVX-512F where the CPU has it
/// (the Winograd products, the cost-volume convs' projections and sums, the direct transposed
/// conv): every output is the same multiply-adds in the same order as in the AVX2 loops, so the
/// bits do not change. Process-wide; default enabled. Each loop reads the switch once, as it
/// starts; not meant to be flipped while a forward runs. Off: the AVX2 loops.
void setAvx512Enabled(bool enabled);
bool avx512Enabled();
/// \brief True when this CPU has AVX-512F as well as AVX2 + FMA.
bool hasAvx512();
/// \brief avx512Enabled() && hasAvx512(): the AVX-512 loops run.
bool avx512Active();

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

/// \brief `t` [B, H, W] low-passed by [1, 2, 1] / 4 along x and y (edges replicated): zero
/// response at the grid's Nyquist frequency, where a stride-2 transposed conv leaves its
/// checkerboard (the head's log scale at the head's grid: a 4 px dot pattern of the input once
/// upsampled). With `dilation` d the taps are d apart: zero response at the period 2 d (d = 2:
/// the cost volume's Nyquist period at the head's grid). Undefined in, undefined out.
torch::Tensor lowPassNyquist(const torch::Tensor& t, int64_t dilation = 1);

/// \brief `cost` [B, D, H, W] (float, CPU) with every level farther than `window` levels from
/// the pixel's lowest cost (its most probable level; the first on ties) raised to 1e30, so a
/// soft-argmin of it averages only the levels around that mode: the window of the inference
/// soft-argmin, which otherwise averages two modes into a depth between them at an edge.
/// window <= 0 returns `cost` itself. A new tensor otherwise; not differentiable.
torch::Tensor windowAroundMinimum(const torch::Tensor& cost, int64_t window);

/// \brief Soft-argmin along dim 1 of a cost volume [B, D, H, W]: sum_d d * softmax(-cost)_d.
/// Returns [B, H, W] in volume levels (0..D-1).
torch::Tensor softArgmin(const torch::Tensor& cost);

/// \brief softArgmin(cost) and, when `cost_var` (the cost's variance, [B, D, H, W]) is defined,
/// the delta-method variance of the soft-argmin (levels^2; undefined otherwise). With
/// u_k = p_k (k - d) sqrt(v_k) (p the softmax) it is sum_jk u_j u_k rho(j - k): the levels' cost
/// perturbations correlated with rho(t) = exp(-t^2 / (2 l^2)), l = `level_correlation` in levels,
/// truncated at |t| <= ceil(3 l). l = 0: independent levels, sum_k p_k^2 (k - d)^2 v_k
/// (docs/propagation.md). After the softmax, one fused loop over the levels for float CPU
/// tensors without gradient; tensor ops otherwise (training: differentiable). Throws
/// c10::Error unless 0 <= l <= 1000.
std::pair<torch::Tensor, torch::Tensor> softArgminMoments(const torch::Tensor& cost,
                                                          const torch::Tensor& cost_var,
                                                          double level_correlation = 0.0);

/// \brief The correlation rho(t) = exp(-t^2 / (2 l^2)) of softArgminMoments for t = 0..K,
/// K = min(ceil(3 l), levels - 1); {1} for l = 0.
std::vector<float> levelCorrelationTaps(double level_correlation, int64_t levels);

/// \brief F::interpolate(t.unsqueeze(1), {h, w}, bilinear, align_corners false).squeeze(1) for
/// t [B, H, W]: the heads' upsampling to the image size. A direct loop for float CPU tensors
/// without gradient (LibTorch's took ~0.5 ms per 160x120 -> 320x240 map, one thread); LibTorch's
/// otherwise.
torch::Tensor upsampleBilinear(const torch::Tensor& t, int64_t h, int64_t w);

/// \brief x = max(scale[c] x + shift[c], 0) per channel c (dim 1), in place, one pass: an
/// eval-mode BatchNorm and its ReLU at inference. Returns false, leaving x untouched, unless x
/// is a contiguous float CPU tensor without gradient of scale.size() channels.
bool affineReluInPlace(torch::Tensor& x, const std::vector<float>& scale,
                       const std::vector<float>& shift);

}  // namespace bayes_stereo::core
