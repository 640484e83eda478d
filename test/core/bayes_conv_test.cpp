#include "bayes_stereo/runtime/bayes_conv.hpp"

#include <gtest/gtest.h>

#include <cmath>

namespace bayes_stereo::core {
namespace {

TEST(BayesConv, KlMatchesClosedFormByHand) {
  // One weight: mu = 0.5, sigma = 0.2, prior 1:
  // KL = log(1/0.2) + (0.04 + 0.25)/2 - 0.5 = 1.6094379 + 0.145 - 0.5 = 1.2544379
  auto kl = gaussianKl(torch::tensor({0.5}), torch::tensor({0.2}), 1.0);
  EXPECT_NEAR(kl.item<double>(), 1.2544379, 1e-6);
  // Equal distributions have zero KL.
  EXPECT_NEAR(gaussianKl(torch::zeros({3}), torch::full({3}, 0.3), 0.3).item<double>(), 0.0, 1e-6);
}

TEST(BayesConv, KlToAnotherPosteriorMatchesClosedFormByHand) {
  // One weight: N(0.5, 0.2^2) against N(0.3, 0.4^2):
  // KL = log(0.4/0.2) + (0.04 + 0.04)/(2 * 0.16) - 0.5 = 0.6931472 + 0.25 - 0.5 = 0.4431472
  auto kl = gaussianKlTo(torch::tensor({0.5}), torch::tensor({0.2}), torch::tensor({0.3}),
                         torch::tensor({0.4}));
  EXPECT_NEAR(kl.item<double>(), 0.4431472, 1e-6);
  // A zero-mean reference is the prior's KL; a posterior against itself has none.
  const auto mu = torch::tensor({0.5, -0.2, 0.1}), sigma = torch::tensor({0.2, 0.05, 0.3});
  EXPECT_NEAR(gaussianKlTo(mu, sigma, torch::zeros({3}), torch::full({3}, 0.7)).item<double>(),
              gaussianKl(mu, sigma, 0.7).item<double>(), 1e-6);
  EXPECT_NEAR(gaussianKlTo(mu, sigma, mu, sigma).item<double>(), 0.0, 1e-6);
}

TEST(BayesConv, LayerKlSumsOverWeights) {
  torch::manual_seed(0);
  BayesConv c(2, 2, 3, 3, 1, true, 0.05);
  const double prior = 0.1;
  // Hand formula over every weight of the layer.
  double expected = 0.0;
  auto mu = c->named_parameters()["weight_mu"].flatten();
  const double s = 0.05;  // softplus(rho) = posterior_sigma_init at construction
  for (int64_t i = 0; i < mu.numel(); ++i) {
    const double m = mu[i].item<double>();
    expected += std::log(prior / s) + (s * s + m * m) / (2 * prior * prior) - 0.5;
  }
  EXPECT_NEAR(c->kl(prior).item<double>(), expected, 1e-3 * std::abs(expected));
  EXPECT_EQ(c->numWeights(), 3 * 2 * 9);
}

TEST(BayesConv, DeterministicLayerHasNoKlAndPlainWeight) {
  BayesConv c(3, 2, 2, 3, 1, false, 0.05);
  EXPECT_EQ(c->kl(1.0).item<double>(), 0.0);
  EXPECT_TRUE(c->named_parameters().contains("weight"));
  EXPECT_FALSE(c->named_parameters().contains("weight_rho"));
}

TEST(BayesConv, SampledWeightsFollowMeanAndStd) {
  torch::manual_seed(1);
  BayesConv c(2, 4, 8, 3, 1, true, 0.3);
  auto mu = c->named_parameters()["weight_mu"].detach();
  SampleContext ctx;
  ctx.mode = SampleMode::kSampled;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(42);
  // Standardised draws (w - mu) / sigma over 200 samples x 288 weights must be ~N(0, 1).
  const int n = 200;
  torch::NoGradGuard ng;
  std::vector<torch::Tensor> draws;
  for (int i = 0; i < n; ++i) draws.push_back((c->weightFor(ctx) - mu) / c->sigma());
  auto z = torch::stack(draws);
  const double mean = z.mean().item<double>(), var = z.var().item<double>();
  // 57600 draws: std error of the mean 0.0042, of the variance ~0.006.
  EXPECT_NEAR(mean, 0.0, 0.02);
  EXPECT_NEAR(var, 1.0, 0.03);
  // Per-weight empirical mean tracks mu (std error 0.3/sqrt(200) = 0.021).
  EXPECT_LT((z.mean(0) * c->sigma()).abs().max().item<double>(), 0.1);
  // Mean mode returns mu exactly.
  ctx.mode = SampleMode::kMean;
  EXPECT_TRUE(torch::equal(c->weightFor(ctx), mu));
}

TEST(BayesConv, FlipoutMeanMatchesMeanWeightsAndVariesPerExample) {
  torch::manual_seed(2);
  BayesConv c(2, 3, 4, 3, 1, true, 0.2);
  auto x = torch::randn({1, 3, 6, 6}).repeat({2, 1, 1, 1});
  SampleContext flip;
  flip.mode = SampleMode::kFlipout;
  flip.generator = at::make_generator<at::CPUGeneratorImpl>(3);
  SampleContext mean;
  torch::NoGradGuard ng;
  auto y = c(x, flip);
  auto ym = c(x, mean);
  // Same input, two examples: Flipout gives each its own perturbation...
  EXPECT_GT((y[0] - y[1]).abs().max().item<float>(), 1e-3);
  // ...unless they are declared copies of one example (the two views of the feature tower).
  flip.flipout_repeat = 2;
  auto yr = c(x, flip);
  EXPECT_LT((yr[0] - yr[1]).abs().max().item<float>(), 1e-6);
  // Averaged over many draws the Flipout output converges to the mean-weight output.
  flip.flipout_repeat = 1;
  auto acc = torch::zeros_like(ym);
  const int n = 400;
  for (int i = 0; i < n; ++i) acc += c(x, flip);
  EXPECT_LT((acc / n - ym).abs().mean().item<float>(), 0.05 * ym.abs().mean().item<float>() + 0.02);
}

}  // namespace
}  // namespace bayes_stereo::core
