#pragma once

#include <torch/torch.h>

#include "bayes_stereo/runtime/bayes_conv.hpp"

// The layer compositions the feature tower and the 3D regulariser share, each with its inference
// fast path: an eval-mode BatchNorm folded into one affine pass, the ReLU in place and, where
// Winograd serves the conv, the sum, the BatchNorm and the ReLU in the conv's output pass. Each
// gives the bits of the modules' composition. BatchNorm: torch::nn::BatchNorm2d or BatchNorm3d.

namespace bayes_stereo::core {

/// relu(bn(x)): at inference one in-place pass x = max(a x + b, 0); otherwise the modules.
template <class BatchNorm>
torch::Tensor bnRelu(BatchNorm& bn, torch::Tensor x);

/// relu(bn(conv(x, w) [+ add])) at inference, `add` a fresh activation (written into when
/// given); otherwise add.add_(conv) and bnRelu().
template <class BatchNorm>
torch::Tensor convAddBnRelu(const BayesConv& conv, BatchNorm& bn, const torch::Tensor& x,
                            const torch::Tensor& w, torch::Tensor add = {});

/// relu(bn(conv(x))), the conv's weight drawn once: Flipout (training) through the module.
template <class BatchNorm>
torch::Tensor convBnRelu(BayesConv& conv, BatchNorm& bn, const torch::Tensor& x,
                         SampleContext& ctx);

/// y + skip, into y where no gradient is recorded (y a fresh activation). The same bits.
torch::Tensor addSkip(torch::Tensor y, const torch::Tensor& skip);

}  // namespace bayes_stereo::core
