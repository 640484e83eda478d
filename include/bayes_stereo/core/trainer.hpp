#pragma once

#include <torch/torch.h>

#include <string>

#include "bayes_stereo/core/gcnet.hpp"

namespace bayes_stereo::core {

/// \brief The paper's training recipe. Plain data; validate() before use.
struct TrainOptions {
  double learning_rate = 1e-3;  ///< RMSProp (paper: 1e-3)
  int crop_width = 256;         ///< px (paper: 256x128 random crops, batch 1)
  int crop_height = 128;
  /// KL of the Bayesian layers is divided by this in the loss: the number of training pixels the
  /// ELBO sums over (examples x pixels per crop), because the data term is a per-pixel mean.
  /// <= 0: planned_examples * crop_width * crop_height.
  double kl_denominator = 0.0;
  long long planned_examples = 20000;  ///< distinct training examples of the schedule
  std::uint64_t seed = 0;              ///< Flipout signs/noise of step k come from (seed, k)
  void validate() const;
  double klDenominator() const;
};

/// \brief Scalars of one optimiser step.
struct TrainStepStats {
  double loss = 0.0;       ///< total (negative ELBO per pixel for probabilistic)
  double data_loss = 0.0;  ///< L1 (gcnet) or Kendall's Laplace NLL (aleatoric variants)
  double kl = 0.0;         ///< KL term after division (0 for deterministic variants)
  double epe = 0.0;        ///< mean |d - d_gt| over valid pixels, px
};

/// \brief L1 over mask: mean |d - gt|. d, gt, mask [B,H,W]; mask 1 = use.
torch::Tensor maskedL1(const torch::Tensor& d, const torch::Tensor& gt, const torch::Tensor& mask);
/// \brief Kendall & Gal: mean over mask of 1/2 exp(-s) |d - gt| + 1/2 s, s = log sigma^2.
torch::Tensor kendallLoss(const torch::Tensor& d, const torch::Tensor& s, const torch::Tensor& gt,
                          const torch::Tensor& mask);

/// \brief One network, its RMSProp optimiser and the step counter. Not thread-safe.
class Trainer {
 public:
  Trainer(GcNet net, const TrainOptions& options);
  /// One step on a pair: left/right [1,3,H,W] normalised, gt [1,H,W] px, mask [1,H,W] {0,1}.
  TrainStepStats step(const torch::Tensor& left, const torch::Tensor& right,
                      const torch::Tensor& gt, const torch::Tensor& mask);
  /// Validation forward (mean weights, eval BN): EPE and data loss, no update.
  TrainStepStats evaluate(const torch::Tensor& left, const torch::Tensor& right,
                          const torch::Tensor& gt, const torch::Tensor& mask);
  long long steps() const { return steps_; }
  void setSteps(long long s) { steps_ = s; }
  GcNet& net() { return net_; }
  /// Optimiser state (for bit-exact --resume).
  void saveOptimizer(const std::string& path);
  void loadOptimizer(const std::string& path);

 private:
  TrainStepStats lossOf(const GcNetOutput& out, const torch::Tensor& gt, const torch::Tensor& mask,
                        bool with_kl, torch::Tensor* total);
  GcNet net_;
  TrainOptions options_;
  torch::optim::RMSprop optimizer_;
  long long steps_ = 0;
};

}  // namespace bayes_stereo::core
