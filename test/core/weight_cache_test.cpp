#include <gtest/gtest.h>

#include <cstring>

#include "bayes_stereo/runtime/bayes_conv.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

bool same(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() &&
         std::memcmp(a.data, b.data, a.total() * a.elemSize()) == 0;
}

// MC samples replay the weights drawn for their seed on earlier frames: the output must be the
// bits of a fresh draw, and a different seed must still give different weights.
TEST(WeightCache, ReplayedSamplesAreBitwiseTheDrawnOnes) {
  cv::Mat big(32, 72, CV_8UC3);
  cv::RNG rng(9);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  const cv::Mat l = big(cv::Rect(3, 0, 64, 32)).clone(), r = big(cv::Rect(0, 0, 64, 32)).clone();
  const std::string spec = "random:probabilistic:tiny:3:posterior_sigma_init=0.02";
  auto cached = StereoModel::load(spec), fresh = StereoModel::load(spec);
  cached->prepare(l, r);
  cv::Mat d1, v1, d2, v2, d3, v3, d4, v4;
  cached->predict(17, d1, v1);  // draws and records
  cached->predict(17, d2, v2);  // replays
  EXPECT_TRUE(same(d1, d2));
  EXPECT_TRUE(same(v1, v2));
  fresh->prepare(l, r);
  fresh->predict(17, d3, v3);
  EXPECT_TRUE(same(d1, d3));
  cached->predict(18, d4, v4);
  EXPECT_FALSE(same(d1, d4));
}

TEST(WeightCache, LayersAppendThenReplayInOrder) {
  BayesConv c(2, 2, 3, 3, 1, true, 0.1);
  std::vector<torch::Tensor> cache;
  SampleContext ctx;
  ctx.mode = SampleMode::kSampled;
  ctx.generator = at::make_generator<at::CPUGeneratorImpl>(1);
  ctx.weight_cache = &cache;
  const auto w = c->weightFor(ctx);
  ASSERT_EQ(cache.size(), 1u);
  ctx.weight_index = 0;
  EXPECT_TRUE(torch::equal(c->weightFor(ctx), w));
  EXPECT_EQ(cache.size(), 1u);
  SampleContext plain;
  plain.mode = SampleMode::kSampled;
  plain.generator = at::make_generator<at::CPUGeneratorImpl>(1);
  EXPECT_TRUE(torch::equal(c->weightFor(plain), w));
}

}  // namespace
}  // namespace bayes_stereo::core
