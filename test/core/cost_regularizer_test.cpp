#include "bayes_stereo/runtime/cost_regularizer.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <set>
#include <string>

#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/volume_conv.hpp"

namespace bayes_stereo::core {
namespace {

// The checkpoint format: GcNet lists the regulariser's tensors under their flat names, in the
// regulariser's order, each once (no "regularizer." copies for the optimiser or a saved file).
TEST(CostRegularizer, GcNetListsItsLayersOnceUnderTheirCheckpointNames) {
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.hints = true;
  GcNet net(o);
  const auto params = net->named_parameters(true);
  std::set<const void*> tensors;
  for (const auto& p : params) {
    EXPECT_EQ(p.key().find("regularizer"), std::string::npos) << p.key();
    tensors.insert(p.value().unsafeGetTensorImpl());
  }
  EXPECT_EQ(tensors.size(), params.size());
  EXPECT_EQ(net->parameters().size(), params.size());
  // Each Bayesian layer once in the KL and the sampling order, too.
  int64_t means = 0;
  for (const auto& p : params)
    if (p.key().size() > 10 && p.key().substr(p.key().size() - 10) == ".weight_mu")
      means += p.value().numel();
  EXPECT_EQ(net->numBayesianWeights(), means);
  for (const char* name : {"volume0_a.weight_mu", "volume0_a.weight_rho", "volume0_a_bn.weight",
                           "volume1_down.weight_mu", "volume0_b_bn.bias", "up0.weight",
                           "up0_bn.weight", "head.weight", "features.out.weight_mu"})
    EXPECT_TRUE(params.contains(name)) << name;
  EXPECT_TRUE(net->named_buffers(true).contains("volume0_a_bn.running_var"));
  // The level-0 and level-1 convs that read the volume take its channels (2F + 2 hints).
  EXPECT_EQ(params["volume0_a.weight_mu"].size(1), net->volumeChannels());
  EXPECT_EQ(params["volume1_down.weight_mu"].size(1), net->volumeChannels());
  // The names run in the order the network always had: features, the 3D layers, the head.
  std::vector<std::string> keys = params.keys();
  const auto at = [&](const std::string& k) {
    return std::find(keys.begin(), keys.end(), k) - keys.begin();
  };
  EXPECT_LT(at("features.out.weight_mu"), at("volume0_a.weight_mu"));
  EXPECT_LT(at("volume0_a.weight_mu"), at("volume0_b.weight_mu"));
  EXPECT_LT(at("volume0_b_bn.bias"), at("volume1_down.weight_mu"));
  EXPECT_LT(at("up0_bn.bias"), at("head.weight"));
}

// infer() on the features equals forward() on the composed volume up to the order of the float
// sums (costVolumeConv3d's factored channel sums).
TEST(CostRegularizer, InferOnTheFeaturesIsForwardOnTheVolume) {
  torch::manual_seed(2);
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.hints = true;
  const int64_t f = o.features, levels = o.max_disparity / o.cost_volume_scale;
  const int64_t h = 4, w = 8;
  CostRegularizer reg(o, 2 * f + 2);
  reg->eval();
  torch::NoGradGuard ng;
  const auto fl = torch::randn({1, f, h, w}), fr = torch::randn({1, f, h, w});
  auto hv = torch::rand({1, 2, levels, h, w});
  const auto mod = GcNetImpl::hintModulation(hv);
  SampleContext a, b;
  const auto vol = torch::cat({GcNetImpl::costVolume(fl, fr, levels) * mod, hv}, 1);
  const auto want = reg->forward(vol, a);
  FactoredVolume in;
  in.fl = fl;
  in.fr = fr;
  in.levels = levels;
  in.modulation = costVolumeModulation(mod, 1, levels, h, w);
  in.hint_volume = hv;
  const auto got = reg->infer(in, b);
  ASSERT_EQ(got.sizes(), want.sizes());
  EXPECT_EQ(got.size(1), o.volume_features);
  EXPECT_LT((got - want).abs().max().item<double>(), 1e-4);
  EXPECT_GT(want.abs().max().item<double>(), 1e-3);  // not all zero
}

}  // namespace
}  // namespace bayes_stereo::core
