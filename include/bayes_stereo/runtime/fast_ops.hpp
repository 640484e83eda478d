#pragma once

#include <torch/torch.h>

#include <utility>
#include <vector>

// The CPU switches and the convolutions have their own headers; this one includes them, so a
// user of the fast ops needs only it.
#include "bayes_stereo/runtime/conv_dispatch.hpp"
#include "bayes_stereo/runtime/cpu_features.hpp"

namespace bayes_stereo::core {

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

/// \brief softArgmin(windowAroundMinimum(cost, window)), bit for bit, in one fused loop for
/// contiguous float CPU tensors without gradient whose H*W is a multiple of 8 (the inference
/// head's case): the windowed copy of the volume is never made, and only the levels in some
/// pixel's window take an exponential. Other tensors take the two calls. [B, D, H, W] ->
/// [B, H, W] in volume levels.
torch::Tensor windowedSoftArgmin(const torch::Tensor& cost, int64_t window);

/// \brief softArgminMoments(windowAroundMinimum(cost, window), cost_var, level_correlation) in
/// the same fused loop (the eligible tensors of windowedSoftArgmin). The mean has the same bits;
/// the variance reads only the levels in some pixel's window, where the windowed copy's other
/// levels weigh p < 1.2e-38: the same bits without level correlation, and at most ~1e-28
/// levels^2 apart with it.
std::pair<torch::Tensor, torch::Tensor> windowedSoftArgminMoments(const torch::Tensor& cost,
                                                                  const torch::Tensor& cost_var,
                                                                  int64_t window,
                                                                  double level_correlation = 0.0);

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
