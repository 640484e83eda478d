// Antithetic Monte-Carlo draws (SamplerOptions::antithetic): samples 2k and 2k+1 share their
// deviates with opposite signs. Each is a posterior sample; the pair's mean has no linear term.
#include <gtest/gtest.h>

#include <cstring>
#include <opencv2/core.hpp>
#include <random>

#include "bayes_stereo/runtime/bayes_conv.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

bool bitwiseEqual(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() &&
         std::memcmp(a.data, b.data, a.total() * a.elemSize()) == 0;
}

// Every pixel of prediction `draw` is mu + s * n (n standard normal from draw.seed), or mu - s * n
// for the antithetic draw: a source linear in its deviates, with known mean and variance.
class LinearSource : public SampleSource {
 public:
  LinearSource(float mu, float s) : mu_(mu), s_(s) {}
  void prepare(const cv::Mat& l, const cv::Mat&) override { size_ = l.size(); }
  void predict(const SampleDraw& draw, cv::Mat& d, cv::Mat& v) const override {
    std::mt19937_64 rng(draw.seed);
    std::normal_distribution<float> n(0.0f, 1.0f);
    const float sign = draw.antithetic ? -1.0f : 1.0f;
    d.create(size_, CV_32FC1);
    for (int y = 0; y < d.rows; ++y)
      for (int x = 0; x < d.cols; ++x) d.at<float>(y, x) = mu_ + sign * s_ * n(rng);
    v = cv::Mat(size_, CV_32FC1, cv::Scalar(0.5));
  }
  bool stochastic() const override { return true; }

 private:
  float mu_, s_;
  cv::Size size_;
};

StereoEstimate run(const std::shared_ptr<SampleSource>& src, int t, bool antithetic, int w = 2,
                   std::uint64_t seed = 3) {
  SamplerOptions so;
  so.num_samples = t;
  so.num_workers = w;
  so.seed = seed;
  so.antithetic = antithetic;
  StereoEstimator est(src, so);
  cv::Mat l(24, 40, CV_8UC3), r;
  cv::RNG rng(4);
  rng.fill(l, cv::RNG::UNIFORM, 0, 255);
  r = l.clone();
  return est.estimate(l, r);
}

TEST(AntitheticSampling, DrawsArePairsOfOneStream) {
  for (std::uint64_t i = 0; i < 10; ++i) {
    const SampleDraw ind = sampleDraw(5, i, false), anti = sampleDraw(5, i, true);
    EXPECT_EQ(ind.seed, sampleSeed(5, i));
    EXPECT_FALSE(ind.antithetic);
    EXPECT_EQ(anti.seed, sampleSeed(5, i / 2));
    EXPECT_EQ(anti.antithetic, i % 2 == 1);
  }
  EXPECT_TRUE(parseSampling("antithetic"));
  EXPECT_FALSE(parseSampling("independent"));
  EXPECT_EQ(samplingName(true), "antithetic");
  EXPECT_THROW(parseSampling("sobol"), ConfigError);
}

TEST(AntitheticSampling, TheAntitheticWeightsMirrorTheDrawnOnesAboutTheMean) {
  BayesConv c(3, 2, 4, 3, 1, true, 0.05);
  SampleContext plus, minus;
  plus.mode = minus.mode = SampleMode::kSampled;
  plus.generator = at::make_generator<at::CPUGeneratorImpl>(21);
  minus.generator = at::make_generator<at::CPUGeneratorImpl>(21);
  minus.antithetic = true;
  const auto wp = c->weightFor(plus), wm = c->weightFor(minus);
  EXPECT_FALSE(torch::allclose(wp, wm));
  EXPECT_TRUE(torch::allclose((wp + wm) / 2, c->weightMean(), 1e-6, 1e-6));
  // Both are samples of the posterior: the same spread about the mean.
  EXPECT_NEAR((wp - c->weightMean()).abs().sum().item<double>(),
              (wm - c->weightMean()).abs().sum().item<double>(), 1e-5);
}

TEST(AntitheticSampling, PairsCancelTheLinearTermAndEq2StillHolds) {
  auto src = std::make_shared<LinearSource>(7.0f, 1.5f);
  // T = 8: the antithetic mean is mu to rounding; independent draws leave MC noise (s / sqrt 8).
  const auto a8 = run(src, 8, true), i8 = run(src, 8, false);
  double amax = 0, imean = 0;
  cv::minMaxLoc(cv::abs(a8.disparity - 7.0f), nullptr, &amax);
  imean = cv::mean(cv::abs(i8.disparity - 7.0f))[0];
  EXPECT_LT(amax, 1e-5);
  EXPECT_GT(imean, 0.1);
  // Large T: the variance of the predictions is still s^2 (2000 pairs: relative std 3.2% per
  // pixel, 0.2% over the 960 pixels), and the aleatoric term is untouched.
  const auto a = run(src, 4000, true);
  EXPECT_NEAR(cv::mean(a.epistemic_variance)[0] / (1.5 * 1.5), 1.0, 0.02);
  EXPECT_NEAR(cv::mean(a.aleatoric_variance)[0], 0.5, 1e-6);
  EXPECT_GT(std::abs(cv::mean(a.epistemic_variance)[0] / (1.4 * 1.4) - 1.0), 0.02);
}

TEST(AntitheticSampling, ANetworkIsBitwiseIdenticalWhateverTheWorkerCount) {
  auto model = [] {
    return StereoModel::load("random:probabilistic:tiny:3:posterior_sigma_init=0.02");
  };
  const auto a = run(model(), 6, true, 1), b = run(model(), 6, true, 3);
  EXPECT_TRUE(bitwiseEqual(a.disparity, b.disparity));
  EXPECT_TRUE(bitwiseEqual(a.epistemic_variance, b.epistemic_variance));
  const auto c = run(model(), 6, false, 2);
  EXPECT_FALSE(bitwiseEqual(a.disparity, c.disparity));
  // The weight cache keys the draw, not only its seed: the antithetic sample is not the replay
  // of its partner, and replaying it gives its own bits.
  auto m = model();
  cv::Mat l(32, 64, CV_8UC3), r;
  cv::RNG rng(2);
  rng.fill(l, cv::RNG::UNIFORM, 0, 255);
  r = l.clone();
  m->prepare(l, r);
  cv::Mat d1, v1, d2, v2, d3, v3;
  m->predict(SampleDraw(9, false), d1, v1);
  m->predict(SampleDraw(9, true), d2, v2);
  m->predict(SampleDraw(9, true), d3, v3);
  EXPECT_FALSE(bitwiseEqual(d1, d2));
  EXPECT_TRUE(bitwiseEqual(d2, d3));
}

}  // namespace
}  // namespace bayes_stereo::core
