#include "bayes_stereo/runtime/gcnet.hpp"

#include <gtest/gtest.h>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"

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

// The one-pass inference volume is the composed training volume, to the bit: with and without
// the modulation and extra channels, with a shift wider than the image, and rounded to bf16.
TEST(GcNet, ModulatedCostVolumeEqualsComposedOps) {
  torch::manual_seed(3);
  const int64_t levels = 9, w = 7;  // levels > w: the last levels are all zero
  auto fl = torch::randn({2, 3, 4, w}), fr = torch::randn({2, 3, 4, w});
  auto mod = torch::rand({2, 1, levels, 4, w}) * 10, extra = torch::randn({2, 2, levels, 4, w});
  const auto composed = torch::cat({GcNetImpl::costVolume(fl, fr, levels) * mod, extra}, 1);
  const auto fused = GcNetImpl::modulatedCostVolume(fl, fr, levels, mod, extra);
  ASSERT_EQ(fused.sizes(), composed.sizes());
  EXPECT_TRUE(torch::equal(fused, composed));
  EXPECT_GT(fused.abs().sum().item<double>(), 1.0);
  EXPECT_TRUE(torch::equal(GcNetImpl::modulatedCostVolume(fl, fr, levels, {}, {}),
                           GcNetImpl::costVolume(fl, fr, levels)));
  const auto bf = GcNetImpl::modulatedCostVolume(fl, fr, levels, mod, extra, torch::kBFloat16);
  EXPECT_EQ(bf.scalar_type(), torch::kBFloat16);
  EXPECT_TRUE(torch::equal(bf, composed.to(torch::kBFloat16)));
  // Misuse is refused: a wrong modulation shape, or features that need a gradient.
  EXPECT_THROW(GcNetImpl::modulatedCostVolume(fl, fr, levels, torch::ones({2, 1, 3, 4, w}), {}),
               c10::Error);
  EXPECT_THROW(GcNetImpl::modulatedCostVolume(fl.clone().requires_grad_(), fr, levels, {}, {}),
               c10::Error);
}

// Inference (no grad: the one-pass volume, bf16 when the 3D convs are, the hint channels'
// convs apart) and the differentiable path give the same disparity for a guided network, in
// float (up to the order of the float sums) and with bf16 3D convs (up to their rounding).
TEST(GcNet, InferenceVolumeGivesTheTrainingPathsOutput) {
  torch::manual_seed(4);
  auto o = ModelOptions::tiny(Variant::kProbabilistic);
  o.hints = true;
  GcNet net(o);
  net->eval();
  const int64_t h = o.sizeMultiple(), w = 2 * o.sizeMultiple();
  auto l = torch::randn({1, 3, h, w}), r = torch::randn({1, 3, h, w});
  // Hinted blocks and blocks without hints (the validity channel is 0 there).
  auto hints = torch::full({1, 1, h, w}, 3.0);
  hints.narrow(3, 0, w / 2).narrow(2, 0, h / 2).zero_();
  for (const bool bf16 : {false, true}) {
    if (bf16 && !bf16Conv3dSupported()) continue;  // float only on this CPU (fast_ops_test)
    setBf16Conv3dEnabled(bf16);
    SampleContext a, b;
    a.mode = b.mode = SampleMode::kMean;
    torch::Tensor with_grad, no_grad;
    with_grad = net->forward(l, r, a, hints).disparity.detach();
    {
      torch::NoGradGuard ng;
      no_grad = net->forward(l, r, b, hints).disparity;
    }
    const auto diff = (with_grad - no_grad).abs();
    if (!bf16) {
      EXPECT_LT(diff.max().item<double>(), 1e-4);
    } else {
      // bf16 convs round their output: the split conv rounds its two parts (measured here: mean
      // 0.007 px, max 0.07 px; bf16 against float is of the same order,
      // docs/history/2026-12-benchmarks-zen5.md).
      EXPECT_LT(diff.mean().item<double>(), 0.02);
      EXPECT_LT(diff.max().item<double>(), 0.5);
    }
    EXPECT_GT(with_grad.abs().max().item<double>(), 0.5);  // a real disparity map, not zeros
  }
  setBf16Conv3dEnabled(false);
}

// The runtime's infer() is the no-gradient forward(), to the bit, for every variant, with the
// mean weights and with drawn ones (the same draw: the same seed).
TEST(GcNet, InferIsForwardWithoutGradient) {
  for (const Variant v : {Variant::kGcNet, Variant::kGcNetAleatoric, Variant::kProbabilistic}) {
    torch::manual_seed(6);
    auto o = ModelOptions::tiny(v);
    o.hints = v == Variant::kProbabilistic;
    GcNet net(o);
    net->eval();
    const int64_t h = o.sizeMultiple(), w = 2 * o.sizeMultiple();
    const auto l = torch::randn({1, 3, h, w}), r = torch::randn({1, 3, h, w});
    const auto hints = o.hints ? torch::full({1, 1, h, w}, 3.0) : torch::Tensor();
    for (const SampleMode mode : {SampleMode::kMean, SampleMode::kSampled}) {
      SampleContext a, b;
      a.mode = b.mode = mode;
      a.generator = at::make_generator<at::CPUGeneratorImpl>(11);
      b.generator = at::make_generator<at::CPUGeneratorImpl>(11);
      a.softargmin_window = b.softargmin_window = 3;
      GcNetOutput fwd;
      {
        torch::NoGradGuard ng;
        fwd = net->forward(l, r, a, hints);
      }
      const auto inf = net->infer(l, r, b, hints);
      EXPECT_TRUE(torch::equal(fwd.disparity, inf.disparity)) << variantName(v);
      EXPECT_EQ(inf.log_var.defined(), o.hasAleatoric());
      if (o.hasAleatoric()) {
        EXPECT_TRUE(torch::equal(fwd.log_var, inf.log_var));
      }
      EXPECT_FALSE(inf.disparity.requires_grad());
    }
  }
}

TEST(GcNet, InferRefusesFlipout) {
  GcNet net(ModelOptions::tiny(Variant::kProbabilistic));
  SampleContext ctx;
  ctx.mode = SampleMode::kFlipout;
  const auto x = torch::zeros({1, 3, 32, 64});
  EXPECT_THROW(net->infer(x, x, ctx), c10::Error);
}

TEST(GcNet, RejectsBadInputShapes) {
  GcNet net(ModelOptions::tiny(Variant::kGcNet));
  SampleContext ctx;
  EXPECT_THROW(net->forward(torch::zeros({1, 3, 30, 64}), torch::zeros({1, 3, 30, 64}), ctx),
               c10::Error);
  EXPECT_THROW(net->infer(torch::zeros({1, 3, 30, 64}), torch::zeros({1, 3, 30, 64}), ctx),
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
