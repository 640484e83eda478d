#pragma once

#include <torch/torch.h>

#include <utility>

namespace bayes_stereo::core {

// The losses of training and of self-supervised adaptation: what the lab's trainer and the
// node's online adaptation both compute.

/// \brief L1 over mask: mean |d - gt|. d, gt, mask [B,H,W]; mask 1 = use.
torch::Tensor maskedL1(const torch::Tensor& d, const torch::Tensor& gt, const torch::Tensor& mask);
/// \brief Kendall & Gal: mean over mask of 1/2 exp(-s) |d - gt| + 1/2 s, s = log sigma^2.
torch::Tensor kendallLoss(const torch::Tensor& d, const torch::Tensor& s, const torch::Tensor& gt,
                          const torch::Tensor& mask);

/// \brief Right view warped into the left by the left disparity: out(x, y) = right(x - d, y)
/// (bilinear). right [B,C,H,W], disparity [B,H,W] px. Also returns the mask [B,H,W] of pixels
/// whose source x - d lies inside the right image.
std::pair<torch::Tensor, torch::Tensor> warpRightToLeft(const torch::Tensor& right,
                                                        const torch::Tensor& disparity);

/// \brief Per-pixel SSIM of two [B,C,H,W] images in [0,1] over 3x3 windows (Monodepth's form),
/// averaged over channels: [B,H,W].
torch::Tensor ssim3x3(const torch::Tensor& x, const torch::Tensor& y);

/// \brief MADNet's photometric reconstruction loss: mean over the valid mask of
/// 0.85 (1 - SSIM)/2 + 0.15 |left - warped right|. left/right [B,3,H,W] in [0,1], disparity
/// [B,H,W] px.
torch::Tensor photometricLoss(const torch::Tensor& left, const torch::Tensor& right,
                              const torch::Tensor& disparity);

}  // namespace bayes_stereo::core
