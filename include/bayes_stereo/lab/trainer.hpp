#pragma once

#include <torch/torch.h>

#include <functional>
#include <string>

#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/self_supervision.hpp"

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
  /// How the KL is shared out (ignored when kl_denominator > 0): kPixel divides it by every
  /// training pixel (planned_examples x crop pixels: the ELBO of a per-pixel likelihood), kImage by
  /// the training images only (planned_examples, as TensorFlow Probability's Flipout layers do
  /// with a per-image mean loss): 32768x the weight at 256x128.
  enum class KlScale { kPixel, kImage } kl_scale = KlScale::kPixel;
  /// Extra factor on the KL term (1 = the ELBO of the chosen scaling); for the ablation.
  double kl_weight = 1.0;
  std::uint64_t seed = 0;  ///< Flipout signs/noise of step k come from (seed, k)

  // Schedule (all in absolute steps, so --resume gives the same rates).
  /// > 0: cosine decay of the learning rate from learning_rate at decay_start to lr_final at the
  /// run's last step. <= 0: constant.
  double lr_final = 0.0;
  long long decay_start = 0;
  /// Linear warm-up over this many steps after warmup_from (a fresh optimiser on warm weights:
  /// RMSProp's first steps are ~10x lr otherwise).
  long long warmup_steps = 0;
  long long warmup_from = 0;

  // Augmentation of the synthetic pairs (on top of the generator's own photometric jitter).
  double asymmetric_jitter = 0.0;  ///< chance that the right view gets its own colour jitter
  double eraser = 0.0;             ///< chance of 1-2 right-view rectangles filled with its mean
  double hint_dropout = 0.2;       ///< hinted models: chance that a step sees no hints at all
  /// Hinted models: chance that a synthetic step's hints are wrong in one region (an ellipse of
  /// 1/8 to 1/3 of the image's width and height whose hints are all shifted by one offset of
  /// 3-16 px, either sign), while images and ground truth stay right (corruptHints()).
  double hint_corruption = 0.0;
  /// Training scenes only (validation keeps the generator's defaults): chance that a layer is
  /// flat (SyntheticOptions::textureless_probability) and that a scene is a camouflage scene.
  double textureless = 0.15;
  double camouflage = 0.0;
  /// Train the refinement only (ModelOptions::refine_blocks > 0): every other parameter is
  /// frozen (not in the optimiser, no gradient) and its BatchNorms stay in eval mode.
  bool refine_only = false;
  /// Every BatchNorm keeps its running statistics during the steps (eval-mode batch norm; its
  /// scale and shift still learn): an adaptation's few scenes would otherwise replace them.
  bool freeze_batch_norm = false;

  void validate() const;
  double klDenominator() const;
  /// Learning rate of step `step` (0-based) of a run that ends at `last_step`.
  double learningRateAt(long long step, long long last_step) const;
};

/// \brief "pixel" or "image" to TrainOptions::KlScale; throws ConfigError otherwise.
TrainOptions::KlScale parseKlScale(const std::string& name);

/// \brief Scalars of one optimiser step.
struct TrainStepStats {
  double loss = 0.0;       ///< total (negative ELBO per pixel for probabilistic)
  double data_loss = 0.0;  ///< L1 (gcnet) or Kendall's Laplace NLL (aleatoric variants)
  double kl = 0.0;         ///< KL term after division (0 for deterministic variants)
  double epe = 0.0;        ///< mean |d - d_gt| over valid pixels, px
};

/// \brief One training example as tensors: left/right [1,3,H,W] normalised, gt [1,H,W] px, mask
/// [1,H,W] {0,1}, hints [1,1,H,W] px or undefined.
struct TrainingBatch {
  torch::Tensor left, right, gt, mask, hints;
};

/// \brief One example of a self-supervised step: left/right [1,3,H,W] normalised, hints
/// [1,1,H,W] px or undefined, and the caller's data loss of the network's output (a scalar).
struct UnlabeledExample {
  torch::Tensor left, right, hints;
  std::function<torch::Tensor(const GcNetOutput&)> data_loss;
};

/// \brief One network, its RMSProp optimiser and the step counter. Not thread-safe.
class Trainer {
 public:
  Trainer(GcNet net, const TrainOptions& options);
  /// One step on a pair: left/right [1,3,H,W] normalised, gt [1,H,W] px, mask [1,H,W] {0,1}.
  /// hints [1,1,H,W] px (0 = none) or undefined; read by hinted models only.
  TrainStepStats step(const torch::Tensor& left, const torch::Tensor& right,
                      const torch::Tensor& gt, const torch::Tensor& mask,
                      const torch::Tensor& hints = {});
  /// One step on a batch of examples, each forwarded alone: the loss is the mean of their data
  /// losses plus the KL term once, so the gradient is that of the batch's ELBO. Example i draws
  /// its Flipout noise from (seed, keys[i]); one example keyed by steps() is step(). The gradient
  /// hook, when set, runs between the backward passes and the update. Stats are the means.
  TrainStepStats stepBatch(const std::vector<TrainingBatch>& examples,
                           const std::vector<long long>& keys);
  /// Called by stepBatch() and stepWithBatch() with the accumulated gradients and the batch's
  /// stats, before the update: data-parallel training averages both over the ranks there. Empty =
  /// none.
  void setGradientHook(std::function<void(TrainStepStats&)> hook) { hook_ = std::move(hook); }
  /// The parameters the optimiser updates (all, or the refinement's with refine_only).
  std::vector<torch::Tensor> trainableParameters() const;
  /// Validation forward (mean weights, eval BN): EPE and data loss, no update.
  TrainStepStats evaluate(const torch::Tensor& left, const torch::Tensor& right,
                          const torch::Tensor& gt, const torch::Tensor& mask,
                          const torch::Tensor& hints = {});
  /// One step on a caller's data loss (self-supervised adaptation): data_loss(output) is a scalar;
  /// the KL term is added as in step(). epe in the result is 0 (no ground truth).
  TrainStepStats stepWith(const torch::Tensor& left, const torch::Tensor& right,
                          const torch::Tensor& hints,
                          const std::function<torch::Tensor(const GcNetOutput&)>& data_loss);
  /// stepWith() on a batch, each example forwarded alone with its Flipout noise from (seed,
  /// keys[i]): each carries 1/n of its data loss and of the KL term, so the gradient is that of the
  /// batch's mean. One example keyed by steps() is stepWith(). The gradient hook runs before the
  /// update. Stats are the means.
  TrainStepStats stepWithBatch(const std::vector<UnlabeledExample>& examples,
                               const std::vector<long long>& keys);
  /// The KL term of every step before its division by the KL denominator (a scalar with
  /// gradient): e.g. PosteriorAnchor::kl(). Empty = the network's KL to its N(0, s^2) prior.
  void setKlTerm(std::function<torch::Tensor()> kl) { kl_term_ = std::move(kl); }
  /// Sets the learning rate of every parameter group from the next step on.
  void setLearningRate(double lr);
  long long steps() const { return steps_; }
  void setSteps(long long s) { steps_ = s; }
  GcNet& net() { return net_; }
  /// Optimiser state (for bit-exact --resume).
  void saveOptimizer(const std::string& path);
  void loadOptimizer(const std::string& path);

 private:
  /// net_->train(), then the frozen part back to eval mode when refine_only and the batch norms
  /// when freeze_batch_norm.
  void setTrainMode();
  torch::Tensor klTerm() const { return kl_term_ ? kl_term_() : net_->kl(); }
  TrainStepStats lossOf(const GcNetOutput& out, const torch::Tensor& gt, const torch::Tensor& mask,
                        bool with_kl, torch::Tensor* total);
  GcNet net_;
  TrainOptions options_;
  torch::optim::RMSprop optimizer_;
  long long steps_ = 0;
  std::function<void(TrainStepStats&)> hook_;
  std::function<torch::Tensor()> kl_term_;
};

}  // namespace bayes_stereo::core
