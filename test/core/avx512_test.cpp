// The AVX-512 loops (setAvx512Enabled) do the AVX2 loops' multiply-adds in the same order for
// every output: switching them must not change a single bit, op by op and for the whole model.
#include <gtest/gtest.h>

#include <opencv2/core.hpp>
#include <tuple>
#include <vector>

#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "bayes_stereo/runtime/volume_conv.hpp"
#include "bayes_stereo/runtime/winograd_conv.hpp"

namespace bayes_stereo::core {
namespace {

// f() with the AVX-512 loops on, then off (the switch restored either way).
template <class F>
std::pair<torch::Tensor, torch::Tensor> bothPaths(F&& f) {
  setAvx512Enabled(true);
  const auto wide = f();
  setAvx512Enabled(false);
  torch::Tensor narrow;
  try {
    narrow = f();
  } catch (...) {
    setAvx512Enabled(true);
    throw;
  }
  setAvx512Enabled(true);
  return {wide, narrow};
}

TEST(Avx512Loops, RunExactlyWhereTheCpuHasAvx512fAndTheSwitchIsOn) {
  const bool cpu = hasAvx2Fma() && __builtin_cpu_supports("avx512f") != 0;
  EXPECT_EQ(hasAvx512(), cpu);
  ASSERT_TRUE(avx512Enabled());
  EXPECT_EQ(avx512Active(), cpu);
  setAvx512Enabled(false);
  EXPECT_FALSE(avx512Active());
  setAvx512Enabled(true);
  EXPECT_EQ(avx512Active(), cpu);
}

// Widths around the 16- and 32-float blocks (4 .. 84 columns: tiles fewer than a vector, tails
// of 4, 8 and 16), one to several bands, 2D and 3D, 4 to 32 outputs, with the epilogue; each
// result also against LibTorch's conv (2e-5 of its largest output, as WinogradConv.*). Without
// AVX2 + FMA neither loop exists: the conv is refused and the wide loops are never active.
TEST(Avx512Loops, WinogradConvGivesTheAvx2Bits) {
  if (!hasAvx2Fma()) {
    EXPECT_FALSE(avx512Active());
    EXPECT_THROW(winogradConv3x3(torch::randn({1, 4, 3, 6, 8}), torch::randn({4, 4, 3, 3, 3})),
                 c10::Error);
    return;
  }
  torch::manual_seed(21);
  torch::NoGradGuard no_grad;
  const std::vector<std::pair<std::vector<int64_t>, int64_t>> cases{
      {{1, 8, 24, 60, 80}, 8}, {{1, 16, 3, 30, 40}, 16}, {{2, 4, 2, 7, 84}, 4},
      {{1, 32, 3, 8, 20}, 32}, {{1, 2, 1, 5, 4}, 8},     {{2, 16, 60, 80}, 16},
      {{1, 12, 9, 36}, 4},     {{1, 3, 40, 40}, 8}};
  for (const auto& [shape, co] : cases) {
    auto x = torch::randn(shape);
    std::vector<int64_t> ws{co, shape[1], 3, 3};
    if (shape.size() == 5) ws.push_back(3);
    auto w = torch::randn(ws);
    const auto [wide, narrow] = bothPaths([&] { return winogradConv3x3(x, w); });
    EXPECT_TRUE(torch::equal(wide, narrow)) << x.sizes() << " -> " << co;
    const auto ref = x.dim() == 5 ? torch::conv3d(x, w, {}, 1, 1) : torch::conv2d(x, w, {}, 1, 1);
    EXPECT_LT((wide - ref).abs().max().item<double>(), 2e-5 * ref.abs().max().item<double>())
        << x.sizes() << " -> " << co;
    // the fused epilogue: add into, BatchNorm affine, ReLU
    std::vector<float> scale(co), shift(co);
    for (int64_t i = 0; i < co; ++i) {
      scale[i] = 0.5f + 0.1f * i;
      shift[i] = -0.2f * i;
    }
    const auto add = torch::randn(wide.sizes());
    const auto [wide2, narrow2] = bothPaths([&] {
      ConvEpilogue ep;
      ep.add = add.clone();
      ep.scale = &scale;
      ep.shift = &shift;
      ep.relu = true;
      return winogradConv(x, w, 1, ep);
    });
    EXPECT_TRUE(torch::equal(wide2, narrow2)) << x.sizes() << " -> " << co << " (epilogue)";
  }
}

// Stride 1 and 2, widths that leave 8-column tails (40 -> 20 at stride 2, 24, 36) or none (80),
// levels past the width, and a hint-like modulation (zeros, ones and peaks); each result also
// against the conv of the modulated volume (1e-5 of its largest output, as VolumeConv.*).
TEST(Avx512Loops, CostVolumeConvGivesTheAvx2Bits) {
  torch::manual_seed(22);
  for (const auto& [levels, h, w] : std::vector<std::tuple<int64_t, int64_t, int64_t>>{
           {24, 60, 80}, {24, 30, 40}, {12, 6, 24}, {40, 5, 36}, {6, 4, 8}, {20, 3, 17}}) {
    const int64_t b = 1, f = 16, o = 8;
    auto fl = torch::randn({b, f, h, w}), fr = torch::randn({b, f, h, w});
    auto wt = torch::randn({o, 2 * f, 3, 3, 3});
    auto raw = torch::rand({b, 1, levels, h, w});
    auto mod = torch::where(raw < 0.3, torch::zeros_like(raw),
                            torch::where(raw < 0.6, torch::ones_like(raw), raw * 10.0));
    const auto m = costVolumeModulation(mod, b, levels, h, w);
    for (const int64_t stride : {1, 2}) {
      const auto [wide, narrow] =
          bothPaths([&] { return costVolumeConv3d(fl, fr, levels, m, wt, stride); });
      EXPECT_TRUE(torch::equal(wide, narrow))
          << "levels " << levels << " h " << h << " w " << w << " stride " << stride;
      const auto ref =
          torch::conv3d(GcNetImpl::costVolume(fl, fr, levels) * mod, wt, {}, stride, 1);
      EXPECT_LT((wide - ref).abs().max().item<double>(), 1e-5 * ref.abs().max().item<double>())
          << "levels " << levels << " h " << h << " w " << w << " stride " << stride;
    }
  }
}

// The direct transposed conv (1, 4 and 8 outputs) on widths of 8 .. 88: 64-, 32- and 16-column
// blocks and their 8-column tails; each result also against LibTorch's transposed conv.
TEST(Avx512Loops, TransposedConvGivesTheAvx2Bits) {
  torch::manual_seed(23);
  torch::NoGradGuard no_grad;
  for (const int64_t co : {1, 4, 8}) {
    for (const int64_t w : {8, 16, 24, 40, 64, 80, 88}) {
      auto x = torch::randn({1, 8, 3, 4, w});
      auto wt = torch::randn({8, co, 3, 3, 3});
      const auto [wide, narrow] = bothPaths([&] { return convTranspose3dS2(x, wt); });
      EXPECT_TRUE(torch::equal(wide, narrow)) << co << " outputs, width " << w;
      EXPECT_LT((wide - at::conv_transpose3d(x, wt, {}, {2, 2, 2}, {1, 1, 1}, {1, 1, 1}))
                    .abs()
                    .max()
                    .item<double>(),
                1e-3)
          << co << " outputs, width " << w;
    }
  }
}

// The shipped default model (guided: SGBM hints) at 320x240: one MC sample's disparity and
// variance.
TEST(Avx512Loops, ModelSampleGivesTheAvx2Bits) {
  auto model = StereoModel::load(BAYES_STEREO_SOURCE_DIR "/models/fast_probabilistic_guided.pt");
  ASSERT_TRUE(model->options().hints);
  cv::Mat left(240, 320, CV_8UC3), right;
  cv::randu(left, 0, 255);
  right = cv::Mat::zeros(left.size(), left.type());
  left(cv::Rect(6, 0, 314, 240)).copyTo(right(cv::Rect(0, 0, 314, 240)));
  model->prepare(left, right);
  const SampleDraw draw{1234, false};
  cv::Mat d1, v1, d2, v2;
  setAvx512Enabled(true);
  model->predict(draw, d1, v1);
  setAvx512Enabled(false);
  model->predict(draw, d2, v2);
  setAvx512Enabled(true);
  ASSERT_EQ(d1.size(), left.size());
  EXPECT_EQ(cv::countNonZero(d1 != d2), 0);
  EXPECT_EQ(cv::countNonZero(v1 != v2), 0);
  // not a constant map: the comparison can see a difference
  double lo = 0, hi = 0;
  cv::minMaxLoc(d1, &lo, &hi);
  EXPECT_GT(hi - lo, 1e-3);
}

}  // namespace
}  // namespace bayes_stereo::core
