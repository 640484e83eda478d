#include "bayes_stereo/runtime/gcnet.hpp"

#include <gtest/gtest.h>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

class GcNetShapes : public ::testing::TestWithParam<std::tuple<Variant, int>> {};

// Every variant x preset structure (scaled down to tiny widths so the test runs in ms).
TEST_P(GcNetShapes, OutputsAtInputResolution) {
  const auto [variant, scale] = GetParam();
  ModelOptions o = ModelOptions::tiny(variant);
  o.cost_volume_scale = scale;  // 2 = paper structure, 4 = fast structure
  o.hourglass_levels = scale == 2 ? 3 : 2;
  o.max_disparity = scale == 2 ? 16 : 32;
  o.validate();
  torch::manual_seed(0);
  GcNet net(o);
  net->eval();
  torch::NoGradGuard ng;
  const int64_t h = o.sizeMultiple(), w = 2 * o.sizeMultiple();
  auto l = torch::randn({1, 3, h, w}), r = torch::randn({1, 3, h, w});
  SampleContext ctx;
  ctx.mode = o.isBayesian() ? SampleMode::kSampled : SampleMode::kMean;
  auto out = net->forward(l, r, ctx);
  EXPECT_EQ(out.disparity.sizes(), (std::vector<int64_t>{1, h, w}));
  EXPECT_EQ(out.log_var.defined(), o.hasAleatoric());
  if (o.hasAleatoric()) {
    EXPECT_EQ(out.log_var.sizes(), out.disparity.sizes());
  }
  // Soft-argmin output lies within the disparity range.
  EXPECT_GE(out.disparity.min().item<float>(), 0.0f);
  EXPECT_LE(out.disparity.max().item<float>(), static_cast<float>(o.max_disparity));
  EXPECT_EQ(net->kl().item<double>() > 0.0, o.isBayesian());
}

INSTANTIATE_TEST_SUITE_P(AllVariants, GcNetShapes,
                         ::testing::Combine(::testing::Values(Variant::kGcNet,
                                                              Variant::kGcNetAleatoric,
                                                              Variant::kProbabilistic),
                                            ::testing::Values(2, 4)));

TEST(GcNet, PaperPresetIsGcNetSized) {
  // The paper's GC-Net has ~2.8M weights (deterministic); the probabilistic twin doubles the
  // 2D/3D conv weights (mean + std) but keeps the transposed convs deterministic.
  GcNet det(ModelOptions::paper(Variant::kGcNet));
  int64_t n = 0;
  for (const auto& p : det->parameters()) n += p.numel();
  EXPECT_GT(n, 2'600'000);
  EXPECT_LT(n, 3'600'000);
  GcNet prob(ModelOptions::paper(Variant::kProbabilistic));
  EXPECT_GT(prob->numBayesianWeights(), 2'000'000);
}

TEST(GcNet, CostVolumePairsLeftXWithRightXMinusD) {
  auto fl = torch::arange(8, torch::kFloat).view({1, 1, 1, 8});
  auto fr = (torch::arange(8, torch::kFloat) + 100).view({1, 1, 1, 8});
  auto v = GcNetImpl::costVolume(fl, fr, 3);  // [1, 2, 3, 1, 8]
  ASSERT_EQ(v.sizes(), (std::vector<int64_t>{1, 2, 3, 1, 8}));
  for (int d = 0; d < 3; ++d)
    for (int x = 0; x < 8; ++x) {
      EXPECT_EQ(v[0][0][d][0][x].item<float>(), x >= d ? x : 0);
      EXPECT_EQ(v[0][1][d][0][x].item<float>(), x >= d ? 100 + x - d : 0);
    }
}

TEST(GcNet, RejectsBadInputShapes) {
  GcNet net(ModelOptions::tiny(Variant::kGcNet));
  SampleContext ctx;
  EXPECT_THROW(net->forward(torch::zeros({1, 3, 30, 64}), torch::zeros({1, 3, 30, 64}), ctx),
               c10::Error);
}

TEST(ModelOptions, ValidateNamesTheField) {
  ModelOptions o = ModelOptions::fast(Variant::kProbabilistic);
  o.max_disparity = 100;  // not a multiple of 4 * 2^3
  try {
    o.validate();
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("max_disparity = 100"), std::string::npos);
  }
  EXPECT_THROW(parseVariant("bayesian"), ConfigError);
  EXPECT_THROW(ModelOptions::fromPreset("huge", Variant::kGcNet), ConfigError);
  const auto p = ModelOptions::paper(Variant::kGcNetAleatoric);
  EXPECT_EQ(ModelOptions::fromJson(p.toJson()), p);
}

}  // namespace
}  // namespace bayes_stereo::core
