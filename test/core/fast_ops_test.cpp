#include "bayes_stereo/runtime/fast_ops.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

namespace bayes_stereo::core {
namespace {

// Runs `f` with the oneDNN path on and off and returns both results.
template <typename Fn>
std::pair<torch::Tensor, torch::Tensor> bothPaths(Fn f) {
  setFastOpsEnabled(true);
  auto fast = f();
  setFastOpsEnabled(false);
  auto ref = f();
  setFastOpsEnabled(true);
  return {fast, ref};
}

TEST(FastOps, Conv3dMatchesReference) {
  torch::manual_seed(1);
  auto x = torch::randn({1, 6, 8, 12, 16});
  auto w = torch::randn({5, 6, 3, 3, 3});
  for (int stride : {1, 2}) {
    auto [fast, ref] = bothPaths([&] { return convNd(x, w, stride, 1); });
    auto lib = torch::conv3d(x, w, {}, stride, 1);
    ASSERT_EQ(fast.sizes(), lib.sizes());
    EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4) << "stride " << stride;
    EXPECT_LT((ref - lib).abs().max().item<float>(), 1e-4);
  }
}

// A bf16 request is honoured only where oneDNN can serve it; elsewhere (an AVX2-only CPU) the
// 3D convs stay in float instead of throwing from at::mkldnn_convolution.
TEST(FastOps, Bf16RequestRunsBf16WhereSupportedAndFloatElsewhere) {
  torch::manual_seed(2);
  auto x = torch::randn({1, 6, 8, 12, 16});
  auto w = torch::randn({5, 6, 3, 3, 3});
  setBf16Conv3dEnabled(false);
  const auto f32 = convNd(x, w, 1, 1);
  setBf16Conv3dEnabled(true);
  EXPECT_TRUE(bf16Conv3dEnabled());
  EXPECT_EQ(bf16Conv3dActive(), bf16Conv3dSupported());
  const auto asked = convNd(x, w, 1, 1);
  setBf16Conv3dEnabled(false);
  ASSERT_EQ(asked.scalar_type(), torch::kFloat);
  const double diff = (asked - f32).abs().max().item<double>();
  if (bf16Conv3dSupported()) {
    EXPECT_GT(diff, 0.0);  // rounded to bf16: not the float result
    EXPECT_LT(diff, 0.05 * f32.abs().max().item<double>());
  } else {
    EXPECT_EQ(diff, 0.0);  // float, bit for bit
  }
}

// The propagation's variance convs have one output channel: a direct loop, not oneDNN.
TEST(FastOps, SingleOutputConv3dMatchesReference) {
  torch::manual_seed(5);
  for (const auto& shape : std::vector<std::vector<int64_t>>{
           {1, 9, 6, 7, 10}, {2, 3, 5, 4, 1}, {1, 17, 4, 6, 9}, {1, 1, 1, 1, 2}}) {
    auto x = torch::randn(shape);
    auto w = torch::randn({1, shape[1], 3, 3, 3});
    for (int stride : {1, 2}) {
      auto fast = convNd(x, w, stride, 1);
      auto lib = torch::conv3d(x, w, {}, stride, 1);
      ASSERT_EQ(fast.sizes(), lib.sizes());
      EXPECT_GT(lib.abs().max().item<float>(), 0.5f);
      EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4)
          << "shape " << x.sizes() << " stride " << stride;
    }
  }
}

// Stride-1 3x3x3 convs of 4 or 8 output channels run as a direct AVX2 loop (where the CPU has
// it): blocks of 16 and 8 pixels, a masked tail, depth and height borders, batches. Rows of a
// multiple of 4 go to winogradConv3x3 unless it is switched off: both ways here.
TEST(FastOps, FewOutputChannelConv3dMatchesReference) {
  torch::manual_seed(7);
  for (const bool winograd : {false, true})
    for (const auto& shape : std::vector<std::vector<int64_t>>{{1, 8, 6, 7, 40},
                                                               {2, 2, 5, 4, 13},
                                                               {1, 16, 1, 1, 3},
                                                               {1, 3, 2, 9, 24},
                                                               {1, 1, 3, 3, 8}}) {
      setWinogradEnabled(winograd);
      for (int64_t co : {4, 8}) {
        auto x = torch::randn(shape);
        auto w = torch::randn({co, shape[1], 3, 3, 3});
        auto fast = convNd(x, w, 1, 1);
        auto lib = torch::conv3d(x, w, {}, 1, 1);
        ASSERT_EQ(fast.sizes(), lib.sizes());
        const float scale = lib.abs().max().item<float>();
        EXPECT_GT(scale, 0.5f);
        // The transforms' rounding is relative (WinogradConv.MatchesLibTorch); outputs reach ~50.
        const float tol = winograd ? 2e-5f * scale : 1e-4f;
        EXPECT_LT((fast - lib).abs().max().item<float>(), tol)
            << "shape " << x.sizes() << " outputs " << co << " winograd " << winograd;
      }
    }
  setWinogradEnabled(true);
}

TEST(FastOps, SingleOutputConv2dMatchesReference) {
  // The 2D one-output-channel convs (the propagation tower's variance) take the same loop as a
  // plane of depth 1; a dilated one (the refinement's) keeps the library's path.
  torch::manual_seed(6);
  for (const auto& shape : std::vector<std::vector<int64_t>>{
           {2, 17, 9, 12}, {1, 3, 5, 1}, {1, 1, 1, 2}, {2, 4, 16, 15}}) {
    auto x = torch::randn(shape);
    auto w = torch::randn({1, shape[1], 3, 3});
    for (int stride : {1, 2}) {
      auto fast = convNd(x, w, stride, 1);
      auto lib = torch::conv2d(x, w, {}, stride, 1);
      ASSERT_EQ(fast.sizes(), lib.sizes());
      EXPECT_GT(lib.abs().max().item<float>(), 1e-3f);  // not all zero
      EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4)
          << "shape " << x.sizes() << " stride " << stride;
    }
  }
  auto x = torch::randn({1, 5, 11, 13});
  auto w = torch::randn({1, 5, 3, 3});
  auto dilated = convNd(x, w, 1, 2, 2);
  EXPECT_LT((dilated - torch::conv2d(x, w, {}, 1, 2, 2)).abs().max().item<float>(), 1e-4);
}

TEST(FastOps, Conv2dMatchesReference) {
  torch::manual_seed(2);
  auto x = torch::randn({2, 3, 17, 22});
  auto w = torch::randn({4, 3, 5, 5});
  auto [fast, ref] = bothPaths([&] { return convNd(x, w, 2, 2); });
  auto lib = torch::conv2d(x, w, {}, 2, 2);
  ASSERT_EQ(fast.sizes(), lib.sizes());
  EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4);
}

TEST(FastOps, TransposedConvMatchesReference) {
  torch::manual_seed(3);
  auto x = torch::randn({1, 6, 3, 5, 4});
  auto w = torch::randn({6, 4, 3, 3, 3});
  auto lib = torch::conv_transpose3d(x, w, {}, 2, 1, 1);
  auto [fast, ref] = bothPaths([&] { return convTranspose3dS2(x, w); });
  ASSERT_EQ(fast.sizes(), lib.sizes());
  EXPECT_EQ(fast.size(2), 6);
  EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4);
  EXPECT_LT((ref - lib).abs().max().item<float>(), 1e-4);
}

// 1, 4 or 8 output channels on rows of a multiple of 8: a direct AVX2 loop (where the CPU has it).
TEST(FastOps, FewOutputChannelTransposedConvMatchesReference) {
  torch::manual_seed(9);
  for (const auto& shape : std::vector<std::vector<int64_t>>{
           {1, 8, 3, 5, 48}, {2, 3, 2, 2, 8}, {1, 16, 1, 1, 16}, {1, 1, 4, 3, 40}}) {
    for (int64_t co : {1, 4, 8}) {
      auto x = torch::randn(shape);
      auto w = torch::randn({shape[1], co, 3, 3, 3});
      const auto lib = torch::conv_transpose3d(x, w, {}, 2, 1, 1);
      const auto fast = convTranspose3dS2(x, w);
      ASSERT_EQ(fast.sizes(), lib.sizes());
      EXPECT_GT(lib.abs().max().item<float>(), 0.5f);
      EXPECT_LT((fast - lib).abs().max().item<float>(), 1e-4)
          << "shape " << x.sizes() << " outputs " << co;
    }
  }
}

TEST(FastOps, TransposedConvGradientsMatchReference) {
  torch::manual_seed(4);
  auto x = torch::randn({1, 3, 2, 3, 4}, torch::requires_grad());
  auto w = torch::randn({3, 2, 3, 3, 3}, torch::requires_grad());
  auto g = torch::randn({1, 2, 4, 6, 8});
  (convTranspose3dS2(x, w) * g).sum().backward();
  auto gx = x.grad().clone(), gw = w.grad().clone();
  x.grad().zero_();
  w.grad().zero_();
  (torch::conv_transpose3d(x, w, {}, 2, 1, 1) * g).sum().backward();
  EXPECT_LT((gx - x.grad()).abs().max().item<float>(), 1e-4);
  EXPECT_LT((gw - w.grad()).abs().max().item<float>(), 1e-4);
}

TEST(FastOps, TransposedConvDepthMeanIsTheMeanOfTheVolume) {
  torch::manual_seed(8);
  // Rows of a multiple of 8 take the direct transposed-conv loop for the 2D part.
  for (const auto& shape : std::vector<std::vector<int64_t>>{
           {1, 8, 6, 5, 7}, {2, 3, 1, 4, 4}, {1, 8, 4, 3, 16}, {2, 2, 3, 2, 8}}) {
    auto x = torch::randn(shape);
    auto w = torch::randn({shape[1], 1, 3, 3, 3});
    const auto volume = torch::conv_transpose3d(x, w, {}, 2, 1, 1).mean(2);
    const auto mean = convTranspose3dS2DepthMean(x, w);
    ASSERT_EQ(mean.sizes(), volume.sizes());
    EXPECT_GT(volume.abs().max().item<float>(), 0.1f);
    EXPECT_LT((mean - volume).abs().max().item<float>(), 1e-5) << "shape " << x.sizes();
  }
  EXPECT_THROW(
      convTranspose3dS2DepthMean(torch::zeros({1, 2, 2, 2, 2}), torch::zeros({2, 2, 3, 3, 3})),
      c10::Error);
}

TEST(FastOps, PixelShuffle3dPlacesPhases) {
  // Channel c*8 + (a*4 + b*2 + e) holds the value for output (2d+a, 2h+b, 2w+e).
  auto x = torch::arange(8, torch::kFloat).view({1, 8, 1, 1, 1});
  auto y = pixelShuffle3d(x);
  ASSERT_EQ(y.sizes(), (std::vector<int64_t>{1, 1, 2, 2, 2}));
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 2; ++b)
      for (int e = 0; e < 2; ++e) EXPECT_EQ(y[0][0][a][b][e].item<float>(), a * 4 + b * 2 + e);
}

TEST(FastOps, PixelShuffle3dMatchesPermuteAndHasGradient) {
  torch::manual_seed(5);
  auto x = torch::randn({2, 16, 3, 4, 5}, torch::requires_grad());
  auto ref =
      x.view({2, 2, 2, 2, 2, 3, 4, 5}).permute({0, 1, 5, 2, 6, 3, 7, 4}).reshape({2, 2, 6, 8, 10});
  auto y = pixelShuffle3d(x);
  ASSERT_EQ(y.sizes(), ref.sizes());
  EXPECT_EQ((y - ref).abs().max().item<float>(), 0.0f);
  auto g = torch::randn_like(y);
  (y * g).sum().backward();
  auto gx = x.grad().clone();
  x.grad().zero_();
  (ref * g).sum().backward();
  EXPECT_EQ((gx - x.grad()).abs().max().item<float>(), 0.0f);
}

TEST(FastOps, SoftArgminOfOneHotCostReturnsItsIndex) {
  for (int k : {0, 3, 7}) {
    auto cost = torch::zeros({1, 8, 2, 3});
    cost.select(1, k).fill_(-100.0);  // lowest cost at level k
    auto d = softArgmin(cost);
    EXPECT_NEAR(d.min().item<float>(), k, 1e-4);
    EXPECT_NEAR(d.max().item<float>(), k, 1e-4);
  }
  // Two equal minima average to their midpoint.
  auto cost = torch::zeros({1, 8, 1, 1});
  cost[0][2].fill_(-100.0);
  cost[0][6].fill_(-100.0);
  EXPECT_NEAR(softArgmin(cost).item<float>(), 4.0, 1e-4);
}

TEST(FastOps, SoftArgminMomentsFusedEqualsTheTensorFormula) {
  // The fused loops (no gradient) against the formula: the AVX2 kernel with its softmax (planes
  // of a multiple of 8: blocks of 16 and 8 pixels; steep costs, whose exponentials underflow) and
  // the loop after torch's softmax (other planes, sizes that cut its chunks); a batch of 2, and a
  // cost view that is not contiguous. With a gradient the same values come from tensor ops, and
  // the gradient flows.
  torch::manual_seed(7);
  for (const auto& [shape, spread] :
       std::vector<std::pair<std::vector<int64_t>, double>>{{{2, 5, 17, 31}, 3.0},
                                                            {{1, 48, 9, 300}, 3.0},
                                                            {{1, 1, 1, 1}, 3.0},
                                                            {{2, 48, 8, 20}, 3.0},
                                                            {{1, 7, 3, 8}, 40.0},
                                                            {{1, 96, 2, 12}, 300.0},
                                                            {{1, 1, 2, 4}, 3.0}}) {
    const auto cost = torch::randn(shape) * spread, var = torch::rand(shape);
    const auto p = torch::softmax(-cost, 1);
    const auto k = torch::arange(shape[1], torch::kFloat).view({1, shape[1], 1, 1});
    const auto d = (p * k).sum(1);
    const auto g = p * (k - d.unsqueeze(1));
    const auto want_var = (g * g * var).sum(1);
    auto [fd, fv] = softArgminMoments(cost, var);
    EXPECT_TRUE(torch::allclose(fd, d, 1e-5, 1e-5)) << cost.sizes();
    EXPECT_TRUE(torch::allclose(fv, want_var, 1e-4, 1e-6)) << cost.sizes();
    EXPECT_FALSE(softArgminMoments(cost, {}).second.defined());
    EXPECT_TRUE(torch::allclose(softArgmin(cost), d, 1e-5, 1e-5));
  }
  const auto two = torch::randn({1, 2, 6, 7, 5});
  EXPECT_TRUE(torch::allclose(softArgmin(two.select(1, 0)), softArgmin(two.select(1, 0).clone()),
                              1e-6, 1e-6));
  auto x = torch::randn({1, 6, 3, 4}, torch::requires_grad());
  const auto y = softArgmin(x);
  EXPECT_TRUE(y.requires_grad());
  y.sum().backward();
  EXPECT_GT(x.grad().abs().sum().item<float>(), 0.0f);
  EXPECT_THROW(softArgminMoments(torch::zeros({1, 4, 2, 2}), torch::zeros({1, 3, 2, 2})),
               c10::Error);
}

TEST(FastOps, SoftArgminCorrelatedVarianceIsTheQuadraticForm) {
  // softArgminMoments with a level correlation l against u^T R u in double, u_k = p_k (k - d)
  // sqrt(v_k), R_jk = exp(-(j - k)^2 / (2 l^2)) for |j - k| <= ceil(3 l): the AVX2 kernel (planes
  // of a multiple of 8), the loop after torch's softmax (other planes) and, with a gradient,
  // tensor ops. l = 0 is the independent-levels variance, bit for bit.
  torch::manual_seed(11);
  for (const auto& shape : std::vector<std::vector<int64_t>>{
           {2, 5, 17, 31}, {1, 48, 8, 20}, {1, 7, 3, 8}, {1, 1, 2, 4}, {1, 48, 9, 30}}) {
    const auto cost = torch::randn(shape) * 3.0, var = torch::rand(shape);
    const int64_t n = shape[1];
    const auto cd = cost.to(torch::kDouble), vd = var.to(torch::kDouble);
    const auto p = torch::softmax(-cd, 1);
    const auto k = torch::arange(n, torch::kDouble).view({1, n, 1, 1});
    const auto d = (p * k).sum(1, true);
    const auto u = p * (k - d) * vd.sqrt();
    for (double l : {0.5, 2.0, 8.0, 1000.0}) {
      const auto rho = levelCorrelationTaps(l, n);
      auto r = torch::zeros({n, n}, torch::kDouble);
      for (int64_t j = 0; j < n; ++j)
        for (int64_t i = 0; i < n; ++i)
          if (std::abs(i - j) < static_cast<int64_t>(rho.size()))
            r[j][i] = std::exp(-0.5 * (i - j) * (i - j) / (l * l));
      const auto want = torch::einsum("bjhw,jk,bkhw->bhw", {u, r, u}).clamp_min(0.0);
      const auto got = softArgminMoments(cost, var, l).second.to(torch::kDouble);
      const double tol = 1e-5 * want.abs().max().item<double>() + 1e-9;
      EXPECT_TRUE(torch::allclose(got, want, 1e-3, tol)) << cost.sizes() << " l " << l;
      const auto graded = softArgminMoments(cost.clone().requires_grad_(), var, l).second;
      EXPECT_TRUE(torch::allclose(graded.detach().to(torch::kDouble), want, 1e-3, tol))
          << cost.sizes() << " l " << l << " (tensor ops)";
    }
    EXPECT_TRUE(torch::equal(softArgminMoments(cost, var, 0.0).second,
                             softArgminMoments(cost, var).second));
  }
  EXPECT_EQ(levelCorrelationTaps(0.0, 10), std::vector<float>{1.0f});
  const auto taps = levelCorrelationTaps(2.0, 48);
  ASSERT_EQ(taps.size(), 7u);  // |t| <= ceil(3 l)
  EXPECT_FLOAT_EQ(taps[0], 1.0f);
  EXPECT_FLOAT_EQ(taps[2], static_cast<float>(std::exp(-0.5)));
  EXPECT_EQ(levelCorrelationTaps(2.0, 4).size(), 4u);  // at most levels - 1
  for (double bad : {-1.0, 1000.5, std::nan("")})
    EXPECT_THROW(levelCorrelationTaps(bad, 8), c10::Error) << bad;
  EXPECT_THROW(softArgminMoments(torch::zeros({1, 4, 2, 2}), torch::ones({1, 4, 2, 2}), -2.0),
               c10::Error);
}

TEST(FastOps, UpsampleBilinearIsLibTorchsInterpolate) {
  namespace F = torch::nn::functional;
  torch::manual_seed(10);
  for (const auto& [shape, size] :
       std::vector<std::pair<std::vector<int64_t>, std::vector<int64_t>>>{
           {{1, 120, 160}, {240, 320}},
           {{2, 5, 7}, {10, 14}},
           {{1, 6, 9}, {13, 20}},
           {{1, 1, 1}, {3, 2}},
           {{1, 8, 8}, {8, 8}},
           {{1, 9, 12}, {4, 5}}}) {
    const auto t = torch::randn(shape);
    const auto want =
        F::interpolate(
            t.unsqueeze(1),
            F::InterpolateFuncOptions().size(size).mode(torch::kBilinear).align_corners(false))
            .squeeze(1);
    const auto got = upsampleBilinear(t, size[0], size[1]);
    ASSERT_EQ(got.sizes(), want.sizes());
    EXPECT_LT((got - want).abs().max().item<float>(), 1e-5) << t.sizes() << " to " << size;
  }
  auto x = torch::randn({1, 3, 4}, torch::requires_grad());
  const auto y = upsampleBilinear(x, 6, 8);
  ASSERT_TRUE(y.requires_grad());
  y.sum().backward();
  EXPECT_GT(x.grad().abs().sum().item<float>(), 0.0f);
  EXPECT_THROW(upsampleBilinear(torch::zeros({1, 1, 2, 2}), 4, 4), c10::Error);
  EXPECT_THROW(upsampleBilinear(torch::zeros({1, 0, 2}), 4, 4), c10::Error);
  EXPECT_THROW(upsampleBilinear(torch::zeros({1, 2, 2}), 0, 4), c10::Error);
}

TEST(FastOps, AffineReluInPlaceIsTheEvalBatchNormAndRelu) {
  torch::manual_seed(8);
  auto x = torch::randn({2, 3, 4, 5, 7});
  x.view(-1)[5] = std::nanf("");
  const std::vector<float> a{0.5f, -2.0f, 1.5f}, b{0.1f, 0.3f, -0.2f};
  const auto want = torch::relu(x * torch::tensor(a).view({1, 3, 1, 1, 1}) +
                                torch::tensor(b).view({1, 3, 1, 1, 1}));
  auto y = x.clone();
  ASSERT_TRUE(affineReluInPlace(y, a, b));
  EXPECT_TRUE(torch::allclose(y, want, 1e-6, 1e-6, /*equal_nan=*/true));
  EXPECT_TRUE(std::isnan(y.view(-1)[5].item<float>()));
  // Against the module: an eval-mode BatchNorm3d with running statistics.
  torch::nn::BatchNorm3d bn(3);
  bn->running_mean.uniform_(-1, 1);
  bn->running_var.uniform_(0.5, 2);
  {
    torch::NoGradGuard no_grad;
    bn->weight.uniform_(-2, 2);
    bn->bias.uniform_(-1, 1);
  }
  bn->eval();
  const auto z = torch::randn({1, 3, 6, 5, 4});
  std::vector<float> sa(3), sb(3);
  for (int c = 0; c < 3; ++c) {
    sa[c] = bn->weight[c].item<float>() /
            std::sqrt(bn->running_var[c].item<float>() + static_cast<float>(bn->options.eps()));
    sb[c] = bn->bias[c].item<float>() - bn->running_mean[c].item<float>() * sa[c];
  }
  auto fused = z.clone();
  ASSERT_TRUE(affineReluInPlace(fused, sa, sb));
  EXPECT_TRUE(torch::allclose(fused, torch::relu(bn(z)).detach(), 1e-5, 1e-6));
  // Refused (x untouched): a channel count that does not match, a non-contiguous tensor.
  auto t = x.transpose(3, 4);
  const auto before = t.clone();
  EXPECT_FALSE(affineReluInPlace(t, a, b));
  EXPECT_TRUE(torch::equal(t.nan_to_num(), before.nan_to_num()));
  EXPECT_FALSE(affineReluInPlace(y, {1.0f}, {0.0f}));
}

}  // namespace
}  // namespace bayes_stereo::core
