#include <gtest/gtest.h>

#include <cstring>
#include <string>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

bool same(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() &&
         std::memcmp(a.data, b.data, a.total() * a.elemSize()) == 0;
}

void pair(cv::Mat& l, cv::Mat& r) {
  cv::Mat big(32, 72, CV_8UC3);
  cv::RNG rng(5);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  l = big(cv::Rect(3, 0, 64, 32)).clone();
  r = big(cv::Rect(0, 0, 64, 32)).clone();
}

TEST(InferenceOptions, DefaultsAreTheNodesAndBadValuesAreRefused) {
  const InferenceOptions d;
  EXPECT_EQ(d.propagation, PropagationMethod::kChannelMeanField);
  EXPECT_EQ(d.weight_cache_bytes, std::size_t{16} << 20);
  d.validate();
  InferenceOptions big;
  big.weight_cache_bytes = kMaxWeightCacheBytes + 1;
  try {
    big.validate();
    FAIL() << "expected ConfigError";
  } catch (const ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("weight_cache_bytes"), std::string::npos);
  }
  InferenceOptions odd;
  odd.propagation = static_cast<PropagationMethod>(7);
  EXPECT_THROW(odd.validate(), ConfigError);
  auto model = StereoModel::load("random:probabilistic:tiny:3");
  EXPECT_THROW(model->setInferenceOptions(big), ConfigError);
  EXPECT_EQ(model->inferenceOptions().weight_cache_bytes, d.weight_cache_bytes);  // unchanged
  for (const auto m : {PropagationMethod::kChannelMeanField, PropagationMethod::kFull})
    EXPECT_EQ(parsePropagationMethod(propagationMethodName(m)), m);
  EXPECT_THROW(parsePropagationMethod("fast"), ConfigError);
}

// The cache only saves draws: without it every sample has the bits it has with it.
TEST(InferenceOptions, WeightCacheOffGivesTheCachedBits) {
  cv::Mat l, r;
  pair(l, r);
  const std::string spec = "random:probabilistic:tiny:3:posterior_sigma_init=0.02";
  auto cached = StereoModel::load(spec), uncached = StereoModel::load(spec);
  InferenceOptions off;
  off.weight_cache_bytes = 0;
  uncached->setInferenceOptions(off);
  cached->prepare(l, r);
  uncached->prepare(l, r);
  for (int pass = 0; pass < 2; ++pass) {  // the second pass replays the cached draws
    cv::Mat d1, v1, d2, v2;
    cached->predict(21, d1, v1);
    uncached->predict(21, d2, v2);
    EXPECT_TRUE(same(d1, d2));
    EXPECT_TRUE(same(v1, v2));
  }
}

// kFull: the mean-weights pass's disparity and the full propagation's epistemic variance, which
// is not the one-pass channel mean field's.
TEST(InferenceOptions, FullPropagationIsTheMeanPassAndAnotherVariance) {
  cv::Mat l, r;
  pair(l, r);
  const std::string spec = "random:probabilistic:tiny:3:posterior_sigma_init=0.02";
  auto fast = StereoModel::load(spec), full = StereoModel::load(spec);
  InferenceOptions o;
  o.propagation = PropagationMethod::kFull;
  full->setInferenceOptions(o);
  fast->prepare(l, r);
  full->prepare(l, r);
  cv::Mat df, af, ef, dg, ag, eg;
  fast->propagate(df, af, ef);
  full->propagate(dg, ag, eg);
  EXPECT_TRUE(cv::checkRange(eg));
  EXPECT_GT(cv::norm(eg, cv::NORM_L1), 0.0);
  EXPECT_FALSE(same(ef, eg));
  EXPECT_LT(cv::norm(df, dg, cv::NORM_INF), 1e-2);  // the means: equal up to the folded BN
}

}  // namespace
}  // namespace bayes_stereo::core
