#include "bayes_stereo/runtime/bayes_conv.hpp"

#include <cmath>

#include "bayes_stereo/runtime/fast_ops.hpp"

namespace bayes_stereo::core {

BayesConvImpl::BayesConvImpl(int dims, int64_t in, int64_t out, int64_t kernel, int64_t stride,
                             bool bayesian, double posterior_sigma_init, int64_t dilation)
    : dims_(dims),
      stride_(stride),
      padding_(dilation * (kernel / 2)),
      dilation_(dilation),
      bayesian_(bayesian) {
  TORCH_CHECK(dims == 2 || dims == 3, "BayesConv: dims must be 2 or 3, got ", dims);
  TORCH_CHECK(dilation >= 1, "BayesConv: dilation must be >= 1, got ", dilation);
  std::vector<int64_t> shape{out, in};
  for (int i = 0; i < dims; ++i) shape.push_back(kernel);
  // He (fan-in) initialisation of the means suits the ReLU that follows every conv.
  const double fan_in = static_cast<double>(in) * std::pow(kernel, dims);
  auto init = torch::randn(shape) * std::sqrt(2.0 / fan_in);
  if (bayesian_) {
    mu_ = register_parameter("weight_mu", init);
    // softplus(rho) = sigma  <=>  rho = log(exp(sigma) - 1)
    const double rho0 = std::log(std::expm1(posterior_sigma_init));
    rho_ = register_parameter("weight_rho", torch::full(shape, rho0));
  } else {
    mu_ = register_parameter("weight", init);
  }
}

void BayesConvImpl::zeroMean() {
  torch::NoGradGuard no_grad;
  mu_.zero_();
}

torch::Tensor BayesConvImpl::sigma() const {
  if (!bayesian_) return torch::zeros_like(mu_);
  return torch::nn::functional::softplus(rho_);
}

torch::Tensor BayesConvImpl::weightFor(SampleContext& ctx) const {
  if (!bayesian_ || ctx.mode == SampleMode::kMean) return mu_;
  if (ctx.weight_cache && ctx.mode == SampleMode::kSampled) {
    auto& cache = *ctx.weight_cache;
    const size_t i = ctx.weight_index++;
    if (i < cache.size()) {
      TORCH_CHECK(cache[i].sizes() == mu_.sizes(), "BayesConv: weight cache entry ", i,
                  " has shape ", cache[i].sizes(), ", this layer ", mu_.sizes());
      return cache[i];
    }
    TORCH_CHECK(i == cache.size(), "BayesConv: weight cache out of order");
    cache.push_back(drawWeights(ctx));
    return cache.back();
  }
  return drawWeights(ctx);
}

torch::Tensor BayesConvImpl::drawWeights(SampleContext& ctx) const {
  auto eps = at::randn(mu_.sizes(), ctx.generator, mu_.options().requires_grad(false));
  return ctx.antithetic ? mu_ - sigma() * eps : mu_ + sigma() * eps;
}

torch::Tensor BayesConvImpl::forward(const torch::Tensor& x, SampleContext& ctx) {
  if (!bayesian_ || ctx.mode != SampleMode::kFlipout) {
    return convNd(x, weightFor(ctx), stride_, padding_, dilation_);
  }
  // Flipout: W = mu + sigma*eps*(s_out s_in^T) per example, computed as two convs.
  const auto rep = ctx.flipout_repeat;
  TORCH_CHECK(rep >= 1 && x.size(0) % rep == 0, "BayesConv: batch ", x.size(0),
              " is not a multiple of flipout_repeat ", rep);
  const auto batch = x.size(0) / rep;
  std::vector<int64_t> in_shape{batch, x.size(1)}, out_shape{batch, mu_.size(0)};
  for (int i = 0; i < dims_; ++i) {
    in_shape.push_back(1);
    out_shape.push_back(1);
  }
  auto opts = x.options().requires_grad(false);
  auto sign_in = at::bernoulli(torch::full(in_shape, 0.5, opts), ctx.generator) * 2 - 1;
  auto sign_out = at::bernoulli(torch::full(out_shape, 0.5, opts), ctx.generator) * 2 - 1;
  if (rep > 1) {
    std::vector<int64_t> reps(in_shape.size(), 1);
    reps[0] = rep;
    sign_in = sign_in.repeat(reps);
    sign_out = sign_out.repeat(reps);
  }
  auto eps = at::randn(mu_.sizes(), ctx.generator, mu_.options().requires_grad(false));
  auto mean_out = convNd(x, mu_, stride_, padding_, dilation_);
  auto pert_out = convNd(x * sign_in, sigma() * eps, stride_, padding_, dilation_) * sign_out;
  return mean_out + pert_out;
}

torch::Tensor gaussianKl(const torch::Tensor& mu, const torch::Tensor& sigma, double prior) {
  // KL(N(m, s^2) || N(0, p^2)) = log(p/s) + (s^2 + m^2) / (2 p^2) - 1/2
  const double p2 = prior * prior;
  return (std::log(prior) - torch::log(sigma) + (sigma * sigma + mu * mu) / (2.0 * p2) - 0.5).sum();
}

torch::Tensor gaussianKlTo(const torch::Tensor& mu, const torch::Tensor& sigma,
                           const torch::Tensor& mu0, const torch::Tensor& sigma0) {
  // KL(N(m, s^2) || N(m0, s0^2)) = log(s0/s) + (s^2 + (m - m0)^2) / (2 s0^2) - 1/2
  const auto d = mu - mu0;
  return (torch::log(sigma0) - torch::log(sigma) +
          (sigma * sigma + d * d) / (2.0 * sigma0 * sigma0) - 0.5)
      .sum();
}

torch::Tensor BayesConvImpl::kl(double prior_sigma) const {
  if (!bayesian_) return torch::zeros({}, mu_.options());
  return gaussianKl(mu_, sigma(), prior_sigma);
}

}  // namespace bayes_stereo::core
