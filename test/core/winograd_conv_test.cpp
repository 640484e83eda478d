#include "bayes_stereo/runtime/winograd_conv.hpp"

#include <gtest/gtest.h>

#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"

namespace bayes_stereo::core {
namespace {

// On a CPU without AVX2 + FMA (the kernels are compiled for it only) convNd never routes here,
// keeps LibTorch's results, and a direct call is refused with an error instead of faulting.
void expectRefusedWithoutAvx2() {
  ASSERT_FALSE(hasAvx2Fma());
  torch::NoGradGuard no_grad;
  auto x = torch::randn({1, 4, 3, 6, 8});
  auto w = torch::randn({4, 4, 3, 3, 3});
  EXPECT_FALSE(winogradServes(x, w, 1, 1, 1));
  EXPECT_THROW(winogradConv3x3(x, w), c10::Error);
  EXPECT_THROW(winogradConv5x5Stride2(torch::randn({1, 3, 8, 16}), torch::randn({4, 3, 5, 5})),
               c10::Error);
  EXPECT_LT((convNd(x, w, 1, 1) - torch::conv3d(x, w, {}, 1, 1)).abs().max().item<double>(), 1e-4);
}

torch::Tensor reference(const torch::Tensor& x, const torch::Tensor& w) {
  return x.dim() == 5 ? torch::conv3d(x, w, {}, 1, 1) : torch::conv2d(x, w, {}, 1, 1);
}

// A 2D row by hand: in = [1 2 3 4], kernel rows zero but the middle one [1 2 3], so
// out[x] = in[x-1] + 2 in[x] + 3 in[x+1] with zero padding: [8 14 20 11]; the 4 outputs come from
// one tile of the transform.
TEST(WinogradConv, OneTileGivesTheHandComputedRow) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  auto x = torch::tensor({1.0f, 2.0f, 3.0f, 4.0f}).view({1, 1, 1, 4});
  auto w = torch::zeros({4, 1, 3, 3});
  w[0][0][1] = torch::tensor({1.0f, 2.0f, 3.0f});
  w[3][0][1][1] = -1.0f;  // output channel 3: -in
  const auto y = winogradConv3x3(x, w);
  ASSERT_EQ(y.sizes(), (std::vector<int64_t>{1, 4, 1, 4}));
  const std::vector<float> want{8, 14, 20, 11};
  for (int i = 0; i < 4; ++i) {
    EXPECT_NEAR(y[0][0][0][i].item<float>(), want[i], 1e-5) << "x = " << i;
    EXPECT_NEAR(y[0][3][0][i].item<float>(), -(i + 1.0f), 1e-5) << "x = " << i;
    EXPECT_EQ(y[0][1][0][i].item<float>(), 0.0f);
  }
}

// Against LibTorch on the shapes the model meets and the edges of the layout: one row, tiles
// fewer than a vector (W = 4, 12), not a multiple of 8 (W = 36) or of the 16-tile block, more
// tiles than a chunk of 320 (40x40), depth 1 and 2, batches, 2D and 3D, 4 to 32 outputs.
// Tolerance: 2e-5 of the largest output (the transforms' rounding measured <= 4e-6).
TEST(WinogradConv, MatchesLibTorch) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  torch::manual_seed(11);
  struct Case {
    std::vector<int64_t> x;
    int64_t co;
  };
  const std::vector<Case> cases{
      {{1, 8, 6, 15, 20}, 8}, {{1, 16, 3, 7, 40}, 16}, {{1, 32, 2, 5, 12}, 32},
      {{2, 3, 5, 3, 36}, 4},  {{1, 1, 1, 1, 4}, 12},   {{1, 5, 2, 40, 40}, 8},
      {{2, 16, 9, 80}, 16},   {{1, 3, 1, 4}, 4},       {{3, 7, 13, 68}, 20},
  };
  for (const auto& c : cases) {
    auto x = torch::randn(c.x);
    std::vector<int64_t> ws{c.co, c.x[1], 3, 3};
    if (c.x.size() == 5) ws.push_back(3);
    auto w = torch::randn(ws);
    const auto want = reference(x, w);
    const auto got = winogradConv3x3(x, w);
    ASSERT_EQ(got.sizes(), want.sizes());
    const double scale = want.abs().max().item<double>();
    EXPECT_GT(scale, 0.5);
    EXPECT_LT((got - want).abs().max().item<double>(), 2e-5 * scale)
        << "input " << x.sizes() << " outputs " << c.co;
  }
}

// GC-Net's first layer through the space-to-depth input: LibTorch's 5x5 stride-2 conv within
// rounding, on GC-Net's shape (batch 2, 3 channels) scaled down, more channels, one row pair.
TEST(WinogradConv, FiveByFiveStride2MatchesLibTorch) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  torch::manual_seed(14);
  for (const auto& [xs, co] : std::vector<std::pair<std::vector<int64_t>, int64_t>>{
           {{2, 3, 24, 32}, 16}, {{1, 5, 2, 8}, 4}, {{1, 3, 10, 48}, 8}}) {
    auto x = torch::randn(xs);
    auto w = torch::randn({co, xs[1], 5, 5});
    const auto want = torch::conv2d(x, w, {}, 2, 2);
    const auto got = winogradConv5x5Stride2(x, w);
    ASSERT_EQ(got.sizes(), want.sizes());
    const double scale = want.abs().max().item<double>();
    EXPECT_GT(scale, 0.5);
    EXPECT_LT((got - want).abs().max().item<double>(), 2e-5 * scale) << "input " << x.sizes();
  }
  auto x = torch::randn({1, 3, 8, 16});
  auto w = torch::randn({4, 3, 5, 5});
  EXPECT_TRUE(winograd5x5Stride2ShapeOk(x, w, 2, 2, 1));
  EXPECT_FALSE(winograd5x5Stride2ShapeOk(x, w, 1, 2, 1));                            // stride
  EXPECT_FALSE(winograd5x5Stride2ShapeOk(torch::randn({1, 3, 8, 12}), w, 2, 2, 1));  // W % 8
  EXPECT_FALSE(winograd5x5Stride2ShapeOk(torch::randn({1, 3, 7, 16}), w, 2, 2, 1));  // odd H
  EXPECT_FALSE(winograd5x5Stride2ShapeOk(x, torch::randn({6, 3, 5, 5}), 2, 2, 1));   // 6 outputs
  EXPECT_FALSE(winograd5x5Stride2ShapeOk(x, torch::randn({4, 3, 3, 3}), 2, 1, 1));   // 3x3
  EXPECT_THROW(winogradConv5x5Stride2(torch::randn({1, 3, 8, 12}), w), c10::Error);
}

// The fused epilogue (add into a tensor, eval BatchNorm, ReLU) gives the bits of the separate
// ops GcNet ran before: y.add_(conv), then affineReluInPlace. Band tails (W = 36: 9 tiles a
// row) and the stride-2 5x5 path included.
TEST(WinogradConv, EpilogueEqualsTheSeparateOps) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  torch::manual_seed(15);
  torch::NoGradGuard no_grad;
  struct Case {
    std::vector<int64_t> x, w;
    int64_t stride;
  };
  for (const auto& c : std::vector<Case>{{{1, 3, 4, 5, 36}, {8, 3, 3, 3, 3}, 1},
                                         {{2, 6, 7, 40}, {4, 6, 3, 3}, 1},
                                         {{2, 3, 12, 16}, {8, 3, 5, 5}, 2}}) {
    auto x = torch::randn(c.x);
    auto w = torch::randn(c.w);
    ASSERT_TRUE(winogradServes(x, w, c.stride, c.stride == 1 ? 1 : 2, 1));
    const auto conv = winogradConv(x, w, c.stride);
    std::vector<float> a, b;
    for (int64_t o = 0; o < c.w[0]; ++o) {
      a.push_back(0.5f + 0.25f * o);
      b.push_back(o % 2 ? -0.75f : 0.5f);
    }
    auto sep = torch::randn(conv.sizes());
    auto add = sep.clone();
    sep.add_(conv);
    ASSERT_TRUE(affineReluInPlace(sep, a, b));
    ConvEpilogue ep;
    ep.add = add;
    ep.scale = &a;
    ep.shift = &b;
    ep.relu = true;
    const auto fused = winogradConv(x, w, c.stride, ep);
    EXPECT_EQ(fused.data_ptr(), add.data_ptr());  // written into the tensor added to
    EXPECT_TRUE(torch::equal(fused, sep)) << "input " << x.sizes();
    EXPECT_GT((sep == 0).sum().item<int64_t>(), 0);  // the ReLU cut some
    // Without the add: the affine map and ReLU of the conv alone.
    auto plain = conv.clone();
    ASSERT_TRUE(affineReluInPlace(plain, a, b));
    ConvEpilogue bn_only;
    bn_only.scale = &a;
    bn_only.shift = &b;
    bn_only.relu = true;
    EXPECT_TRUE(torch::equal(winogradConv(x, w, c.stride, bn_only), plain));
  }
  ConvEpilogue bad;
  bad.add = torch::zeros({1, 4, 2, 2});
  EXPECT_THROW(winogradConv(torch::randn({1, 2, 2, 8}), torch::randn({4, 2, 3, 3}), 1, bad),
               c10::Error);
}

// Each output is summed by one thread in one order: any thread count, the same bits.
TEST(WinogradConv, ThreadCountDoesNotChangeTheBits) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  torch::manual_seed(12);
  auto x = torch::randn({1, 8, 5, 30, 40});
  auto w = torch::randn({8, 8, 3, 3, 3});
  const int before = at::get_num_threads();
  at::set_num_threads(1);
  const auto one = winogradConv3x3(x, w);
  at::set_num_threads(2);
  const auto two = winogradConv3x3(x, w);
  at::set_num_threads(before);
  EXPECT_TRUE(torch::equal(one, two));
}

TEST(WinogradConv, ShapesItDoesNotServeAreRefused) {
  auto x = torch::randn({1, 4, 3, 6, 8});
  auto w = torch::randn({4, 4, 3, 3, 3});
  EXPECT_TRUE(winogradShapeOk(x, w, 1, 1, 1));
  EXPECT_FALSE(winogradShapeOk(x, w, 2, 1, 1));                               // stride
  EXPECT_FALSE(winogradShapeOk(x, w, 1, 2, 2));                               // dilation
  EXPECT_FALSE(winogradShapeOk(x, torch::randn({6, 4, 3, 3, 3}), 1, 1, 1));   // 6 outputs
  EXPECT_FALSE(winogradShapeOk(x, torch::randn({4, 4, 5, 5, 5}), 1, 2, 1));   // 5x5x5
  EXPECT_FALSE(winogradShapeOk(torch::randn({1, 4, 3, 6, 10}), w, 1, 1, 1));  // W % 4
  EXPECT_FALSE(winogradShapeOk(x.to(torch::kDouble), w.to(torch::kDouble), 1, 1, 1));
  EXPECT_FALSE(winogradShapeOk(torch::randn({1, 3, 3, 6, 8}), w, 1, 1, 1));  // channels
  EXPECT_THROW(winogradConv3x3(torch::randn({1, 4, 3, 6, 10}), w), c10::Error);
}

// convNd takes it for the shapes it serves (the same bits as calling it), and the switch puts
// the previous path back (the direct loop here: within rounding, not the same bits).
TEST(WinogradConv, ConvNdRoutesThroughItUnlessSwitchedOff) {
  if (!hasAvx2Fma()) return expectRefusedWithoutAvx2();
  torch::manual_seed(13);
  torch::NoGradGuard no_grad;
  auto x = torch::randn({1, 8, 4, 9, 24});
  auto w = torch::randn({8, 8, 3, 3, 3});
  ASSERT_TRUE(winogradEnabled());
  const auto on = convNd(x, w, 1, 1);
  EXPECT_TRUE(torch::equal(on, winogradConv3x3(x, w)));
  setWinogradEnabled(false);
  const auto off = convNd(x, w, 1, 1);
  setWinogradEnabled(true);
  EXPECT_FALSE(torch::equal(on, off));
  EXPECT_LT((on - off).abs().max().item<double>(), 1e-4);
  // With a gradient to record, oneDNN's path (autograd) as before.
  auto xg = x.clone().requires_grad_(true);
  torch::AutoGradMode grad(true);
  const auto y = convNd(xg, w, 1, 1);
  EXPECT_TRUE(y.requires_grad());
}

}  // namespace
}  // namespace bayes_stereo::core
