#pragma once

#include <torch/torch.h>

namespace bayes_stereo::core {

/// \brief How Bayesian layers produce their weights in one forward. Independent of train/eval.
enum class SampleMode {
  kMean,     ///< W = mu (deterministic; also what deterministic layers always do)
  kSampled,  ///< W = mu + sigma * eps, one eps per layer per forward (inference, Eq. 1/2)
  kFlipout,  ///< Flipout (Wen et al. 2018): shared eps, per-example random signs (training)
};

/// \brief Per-forward sampling state. The generator is owned by the caller; one per thread.
struct SampleContext {
  SampleMode mode = SampleMode::kMean;
  at::Generator generator;  ///< undefined -> LibTorch's default generator
  /// Flipout only: the batch is this many stacked copies of one set of examples (the two views
  /// of the shared feature tower), which must share their random signs.
  int64_t flipout_repeat = 1;
  /// kSampled only: negate every standard-normal deviate drawn (the antithetic draw of the same
  /// generator stream, W = mu - sigma * eps).
  bool antithetic = false;
  /// kSampled only, optional: a per-seed cache of the drawn weights, one tensor per Bayesian layer
  /// in forward order. Layer i replays entry i when it exists, else draws and appends it, so a
  /// forward with a filled cache computes what the drawing forward did without the draws.
  std::vector<torch::Tensor>* weight_cache = nullptr;
  size_t weight_index = 0;  ///< next entry of weight_cache
  /// Inference only (GcNetImpl::infer, or forward without gradient): the soft-argmin averages the
  /// levels within this many head levels of each pixel's most probable one (windowAroundMinimum);
  /// 0 = every level, as in training.
  int64_t softargmin_window = 0;
  /// Inference only: return the maps at the head's resolution (the network's own output grid,
  /// 1 / headScale() of the input) instead of bilinearly upsampled to the input size.
  bool head_resolution = false;
};

/// \brief Conv layer (2D or 3D, square kernel, no bias: a BatchNorm follows) whose weights are
/// either plain (`weight`) or Bayesian: W ~ N(mu, softplus(rho)^2) (`weight_mu`, `weight_rho`).
/// Parameter names are the checkpoint format and frozen.
class BayesConvImpl : public torch::nn::Module {
 public:
  /// Zero padding of dilation * (kernel / 2): stride 1 keeps the size for any dilation.
  BayesConvImpl(int dims, int64_t in, int64_t out, int64_t kernel, int64_t stride, bool bayesian,
                double posterior_sigma_init, int64_t dilation = 1);
  /// input [B,C,H,W] (dims 2) or [B,C,D,H,W] (dims 3).
  torch::Tensor forward(const torch::Tensor& input, SampleContext& ctx);
  /// Closed-form KL(q || N(0, prior_sigma^2)) summed over the weights (0 when not Bayesian).
  torch::Tensor kl(double prior_sigma) const;
  /// Posterior std softplus(rho) (or zeros when not Bayesian), same shape as the weights.
  torch::Tensor sigma() const;
  /// The weights a forward in `ctx` would use (kMean / kSampled).
  torch::Tensor weightFor(SampleContext& ctx) const;
  bool bayesian() const { return bayesian_; }
  int64_t numWeights() const { return mu_.numel(); }
  /// Posterior mean (or the plain weights), [out, in, k...].
  const torch::Tensor& weightMean() const { return mu_; }
  int64_t stride() const { return stride_; }
  int64_t padding() const { return padding_; }
  int64_t dilation() const { return dilation_; }
  /// Sets the posterior means to zero (a layer whose output starts at exactly 0).
  void zeroMean();

 private:
  torch::Tensor drawWeights(SampleContext& ctx) const;  // mu +- sigma * eps, eps from ctx

  int dims_;
  int64_t stride_, padding_, dilation_;
  bool bayesian_;
  torch::Tensor mu_, rho_;  // rho_ undefined when not Bayesian
};
TORCH_MODULE(BayesConv);

/// \brief Closed-form KL(N(mu, sigma^2) || N(0, prior^2)), summed (tensors of one shape).
torch::Tensor gaussianKl(const torch::Tensor& mu, const torch::Tensor& sigma, double prior);
/// \brief Closed-form KL(N(mu, sigma^2) || N(mu0, sigma0^2)), summed (tensors of one shape).
torch::Tensor gaussianKlTo(const torch::Tensor& mu, const torch::Tensor& sigma,
                           const torch::Tensor& mu0, const torch::Tensor& sigma0);

}  // namespace bayes_stereo::core
