// The KL to a trained posterior (the prior of an adaptation) and batch norms that keep their
// running statistics.
#include "bayes_stereo/runtime/posterior_anchor.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"

namespace bayes_stereo::core {
namespace {

GcNet tinyNet(int refine_blocks = 0) {
  torch::manual_seed(3);
  ModelOptions o = ModelOptions::tiny(Variant::kProbabilistic);
  o.refine_blocks = refine_blocks;
  return GcNet(o);
}

/// The first Bayesian layer of `net` in module order.
std::shared_ptr<BayesConvImpl> firstBayesian(const GcNet& net) {
  for (const auto& m : net->modules(false)) {
    auto layer = std::dynamic_pointer_cast<BayesConvImpl>(m);
    if (layer && layer->bayesian()) return layer;
  }
  return nullptr;
}

TEST(PosteriorAnchor, IsZeroAtTheStartAndTheGaussianKlOfAMovedMean) {
  GcNet start = tinyNet(), net = tinyNet();
  const PosteriorAnchor anchor(net, start);
  ASSERT_GT(anchor.layers(), 0u);
  EXPECT_NEAR(anchor.kl().item<double>(), 0.0, 1e-6);
  // Moving one layer's means by delta (sigmas unchanged): KL = sum delta^2 / (2 sigma0^2).
  const auto layer = firstBayesian(net);
  ASSERT_TRUE(layer);
  const double delta = 0.01;
  const double want = (delta * delta / (2.0 * layer->sigma().detach().to(torch::kDouble).pow(2)))
                          .sum()
                          .item<double>();
  {
    torch::NoGradGuard no_grad;
    const_cast<torch::Tensor&>(layer->weightMean()).add_(delta);
  }
  const auto kl = anchor.kl();
  EXPECT_NEAR(kl.item<double>(), want, 1e-3 * want);
  // The term has a gradient to the adapted network's means, and the anchor kept its own copy.
  kl.backward();
  ASSERT_TRUE(layer->weightMean().grad().defined());
  EXPECT_GT(layer->weightMean().grad().abs().max().item<double>(), 0.0);
  EXPECT_EQ((firstBayesian(start)->weightMean() - layer->weightMean()).abs().max().item<double>() >
                0.5 * delta,
            true);
}

TEST(PosteriorAnchor, RefusesAnotherArchitecture) {
  EXPECT_THROW(PosteriorAnchor(tinyNet(1), tinyNet(0)), ConfigError);
  EXPECT_THROW(PosteriorAnchor(tinyNet(0), GcNet(nullptr)), ConfigError);
}

TEST(PosteriorAnchor, BatchNormsKeepTheirRunningStatistics) {
  for (const bool keep : {true, false}) {
    GcNet net = tinyNet();
    net->train();
    if (keep) keepBatchNormStatistics(*net);
    std::vector<torch::Tensor> before;
    for (const auto& b : net->named_buffers())
      if (b.key().find("running_mean") != std::string::npos) before.push_back(b.value().clone());
    ASSERT_FALSE(before.empty()) << "the tiny model has batch norms";
    const auto left = torch::rand({1, 3, 32, 64}), right = torch::rand({1, 3, 32, 64});
    SampleContext ctx;
    net->forward(left, right, ctx);
    double moved = 0.0;
    std::size_t i = 0;
    for (const auto& b : net->named_buffers())
      if (b.key().find("running_mean") != std::string::npos)
        moved = std::max(moved, (b.value() - before[i++]).abs().max().item<double>());
    if (keep) {
      EXPECT_EQ(moved, 0.0);
    } else {
      EXPECT_GT(moved, 1e-4);
    }
  }
}

}  // namespace
}  // namespace bayes_stereo::core
