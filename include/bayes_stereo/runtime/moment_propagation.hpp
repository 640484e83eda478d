#pragma once

#include <torch/torch.h>

#include <memory>
#include <string>
#include <vector>

#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core {

/// \brief First two moments of a tensor of independent Gaussian-approximated activations.
/// `var` undefined means exactly zero variance (a deterministic input).
struct Moments {
  torch::Tensor mean;
  torch::Tensor var;
};

/// \brief Moments of y = conv(x, W) with x ~ (m, v) elementwise independent and W ~ N(mu, sigma^2)
/// independent of x and of each other: mean conv(m, mu), variance conv(v, mu^2 + sigma^2) +
/// conv(m^2, sigma^2) (exact under those assumptions). `sigma` undefined = deterministic weights.
Moments propagateConv(const Moments& x, const torch::Tensor& mu, const torch::Tensor& sigma,
                      int64_t stride, int64_t padding, int64_t dilation = 1);

/// \brief Moments of max(0, x) for x ~ N(m, v) (rectified Gaussian, closed form):
/// E = m Phi(a) + s phi(a), Var = v [a^2 Phi Q + Phi + a phi (Q - Phi) - phi^2], a = m / s,
/// s = sqrt(v), Q = 1 - Phi (written so that it does not cancel for large |a|).
Moments propagateRelu(const Moments& x);

/// \brief Mean and delta-method variance of the soft-argmin sum_k k softmax(-c)_k along dim 1 of
/// cost moments [B,D,H,W] (levels units): Var ~= sum_jk u_j u_k rho(j - k) with
/// u_k = p_k (k - d) sqrt(v_k), p = softmax(-E c), and the levels' cost perturbations correlated
/// with rho(t) = exp(-t^2 / (2 l^2)), l = `level_correlation` levels (softArgminMoments). l = 0:
/// independent levels, Var ~= sum_k p_k^2 (k - d)^2 v_k. `window` > 0: only the levels within
/// `window` of each pixel's lowest mean cost (windowAroundMinimum).
Moments propagateSoftArgmin(const Moments& cost, double level_correlation = 0.0,
                            int64_t window = 0);

/// \brief The channel mean field's ReLU (MomentPropagator::forwardFast): the mean plus a
/// per-channel `shift` (undefined: none), the variance clamped at 0 and multiplied by the share
/// of channels whose shifted mean is > 0 (Var relu(x) ~= 1[m > 0] v, linearised), the mean
/// rectified. `y.mean` [B,C,...], `y.var` [B,1,...] (or undefined). One pass over contiguous
/// float tensors, written in place; other inputs take the same result through tensor ops.
Moments linearisedRelu(Moments y, const torch::Tensor& shift);

/// \brief Sampling-free epistemic variance of a probabilistic GC-Net (docs/propagation.md):
/// one pass that carries the mean and the variance of every activation under the Gaussian weight
/// posterior through the whole network.
///
/// Built once per network (folds the eval-mode BatchNorms into the convs and caches the variance
/// weights); forward() only reads that cache and may run on several threads at once. The network
/// must not be trained while a propagator built from it is in use.
class MomentPropagator {
 public:
  explicit MomentPropagator(const GcNet& net);
  /// Inputs as GcNetImpl::infer. Returns the propagated disparity moments [B,H,W] at the input
  /// resolution, px and px^2 (mean: the propagated mean, not the mean-weights disparity).
  /// `level_correlation`: propagateSoftArgmin's l, in levels of the head's volume (the
  /// soft-argmin's; 0: independent levels).
  /// `softargmin_window`, `head_resolution`: as SampleContext's (0 / false: as in training,
  /// maps at the input resolution).
  Moments forward(const torch::Tensor& left, const torch::Tensor& right,
                  const torch::Tensor& hints = {}, double level_correlation = 0.0,
                  int64_t softargmin_window = 0, bool head_resolution = false) const;

  /// \brief The fast approximation (docs/propagation.md, "channel mean field"): the means are
  /// the mean-weights forward exactly (ReLU linearised: Var relu(x) ~= 1[m > 0] v), and each
  /// activation's variance is carried as one map per position, the mean over its channels, so
  /// every variance conv has one output channel. Returns the disparity moments as forward() (the
  /// mean is then the mean-weights disparity) and, for models with the aleatoric head, its log
  /// Laplace scale [B,H,W] in `log_scale` (as GcNetImpl::infer's log_var).
  Moments forwardFast(const torch::Tensor& left, const torch::Tensor& right,
                      const torch::Tensor& hints, torch::Tensor* log_scale,
                      double level_correlation = 0.0, int64_t softargmin_window = 0,
                      bool head_resolution = false) const;

 private:
  struct Layer {
    bool transposed = false;  ///< Deconv3d (deterministic) instead of BayesConv
    int64_t stride = 1, padding = 1, dilation = 1;
    torch::Tensor w_mean;  ///< mu * a (a: the folded BatchNorm scale per output channel)
    torch::Tensor w_mm;    ///< (mu^2 + sigma^2) a^2: multiplies the input variance
    torch::Tensor w_ss;    ///< sigma^2 a^2: multiplies the input mean squared (undefined: 0)
    torch::Tensor w_cat;   ///< [w_mm, w_ss] along the input channels (one conv for both)
    torch::Tensor shift;   ///< folded BatchNorm shift (undefined: none)
    /// forwardFast's variance weights, one output channel: [1, 1 + Cin, k...] over [v, m^2]
    /// (v: the channel-mean variance), or [1, 1, k...] over v alone for deterministic weights.
    torch::Tensor w_fast;
    bool relu = false;
  };
  /// Sets l's weights from w (and sigma, undefined: deterministic) with the eval-mode BatchNorm
  /// bn_module (null: none) folded in along dimension out_dim (the output channels).
  static void foldWeights(Layer& l, const torch::Tensor& w, const torch::Tensor& sigma,
                          int64_t out_dim, const std::shared_ptr<torch::nn::Module>& bn_module);
  /// The BayesConv `name` of root (and its BatchNorm `bn`, empty: none) as a layer.
  static Layer convLayer(const torch::nn::Module& root, const std::string& name,
                         const std::string& bn, bool relu);
  /// The Deconv3d `name` of root (and its BatchNorm `bn`, empty: none) as a layer.
  static Layer deconvLayer(const torch::nn::Module& root, const std::string& name,
                           const std::string& bn, bool relu);
  Moments apply(const Layer& l, const Moments& x) const;
  Moments applyFast(const Layer& l, const Moments& x) const;
  /// applyFast when fast, apply otherwise.
  Moments applyLayer(const Layer& l, const Moments& x, bool fast) const;
  /// applyFast's tail: the folded BatchNorm shift, v >= 0, the linearised ReLU.
  Moments finishFast(const Layer& l, Moments y) const;
  Moments run(const torch::Tensor& left, const torch::Tensor& right, const torch::Tensor& hints,
              bool fast, torch::Tensor* log_scale, double level_correlation,
              int64_t softargmin_window, bool head_resolution) const;
  /// The 2D tower's output moments, both views as one batch [2B,F,H/s,W/s] (var: [2B,1,...]
  /// when fast).
  Moments tower(const torch::Tensor& left, const torch::Tensor& right, bool fast) const;
  /// The hourglass's down path from the tower's output x: each level's output (the skips).
  std::vector<Moments> volumeEncoder(const Moments& x, const torch::Tensor& hints, int64_t levels,
                                     bool fast) const;
  /// The hourglass's up path: the skips summed back up to level 0's resolution.
  Moments volumeDecoder(std::vector<Moments> skip, bool fast) const;
  /// The head's cost channel [B,D,H,W] with its variance, from the up path's output z.
  Moments headCost(const Moments& z, bool fast) const;
  /// The refinement's moments: d (px, px^2, at the head's resolution) refined, given the left
  /// image at full resolution and the head's log scale (mean only; undefined without the head).
  Moments refine(const torch::Tensor& left, Moments d, const torch::Tensor& ls, bool fast) const;

  ModelOptions options_;
  std::vector<Layer> down_, res_, volume_, up_;
  Layer out_, head_;
  // The residual refinement (options_.refine_blocks > 0): in, 2 per block, out.
  std::vector<Layer> refine_;
};

}  // namespace bayes_stereo::core
