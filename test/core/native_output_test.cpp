// The inference outputs at the network's own grid: the windowed soft-argmin, the head-resolution
// maps and their upsampling to the input size, and the checkpoint field that carries the window.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <tuple>
#include <vector>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/fast_ops.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "bayes_stereo/runtime/upsampling.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

TEST(SoftArgminWindow, AveragesOnlyTheLevelsAroundTheMostProbableOne) {
  // One pixel with two modes: levels 2 (cost 0) and 8 (cost 0.3); the plain soft-argmin lands
  // between them, the windowed one near 2.
  auto cost = torch::full({1, 10, 1, 2}, 6.0f);
  cost.index_put_({0, 2, 0, 0}, 0.0f);
  cost.index_put_({0, 8, 0, 0}, 0.3f);
  cost.index_put_({0, 5, 0, 1}, 0.0f);  // a unimodal pixel beside it
  const auto plain = softArgmin(cost);
  const auto w = windowAroundMinimum(cost, 1);
  EXPECT_TRUE(torch::equal(windowAroundMinimum(cost, 0), cost));
  // Outside levels 1..3 the first pixel's costs are raised; inside they are kept.
  for (int k = 0; k < 10; ++k) {
    const float v = w.index({0, k, 0, 0}).item<float>();
    if (k >= 1 && k <= 3) {
      EXPECT_FLOAT_EQ(v, cost.index({0, k, 0, 0}).item<float>()) << k;
    } else {
      EXPECT_GE(v, 1e29f) << k;
    }
  }
  // By hand: softmax of -(6, 0, 6) over levels 1..3.
  const double e6 = std::exp(-6.0), dw = (1 * e6 + 2 * 1.0 + 3 * e6) / (2 * e6 + 1.0);
  const auto windowed = softArgmin(w);
  EXPECT_NEAR(windowed.index({0, 0, 0}).item<float>(), dw, 1e-5);
  EXPECT_GT(plain.index({0, 0, 0}).item<float>(), 3.5f);  // the averaged wrong depth
  // The unimodal pixel: the window (levels 4..6, symmetric) gives its mode exactly; the plain
  // soft-argmin is pulled 0.012 levels down by the far levels' e^-6 weights (5 below, 4 above).
  EXPECT_NEAR(windowed.index({0, 0, 1}).item<float>(), 5.0f, 1e-5);
  EXPECT_NEAR(plain.index({0, 0, 1}).item<float>(), 5.0f, 0.02);
}

TEST(SoftArgminWindow, TiesKeepTheFirstMinimumAndBadInputsAreRefused) {
  auto cost = torch::zeros({1, 6, 1, 1});
  const auto w = windowAroundMinimum(cost, 1);
  EXPECT_FLOAT_EQ(w.index({0, 1, 0, 0}).item<float>(), 0.0f);
  EXPECT_GE(w.index({0, 2, 0, 0}).item<float>(), 1e29f);
  EXPECT_THROW(windowAroundMinimum(torch::zeros({6, 1, 1}), 1), c10::Error);
}

TEST(SoftArgminWindow, TheFusedLoopHasTheBitsOfTheWindowedCopy) {
  // windowedSoftArgmin must equal softArgmin(windowAroundMinimum(.)) bit for bit: on volumes of
  // the head's shape class (smooth along the levels, two modes at some pixels), with ties,
  // windows reaching past both ends, blocks of 16 and of 8 pixels, and a batch of 2.
  torch::manual_seed(3);
  for (const auto& [levels, h, w, window] :
       std::vector<std::tuple<int64_t, int64_t, int64_t, int64_t>>{
           {48, 6, 40, 3}, {48, 5, 8, 1}, {12, 4, 24, 2}, {7, 2, 8, 10}, {48, 3, 16, 0}}) {
    auto cost = torch::randn({2, levels, h, w}) * 3.0;
    cost = cost + (torch::arange(levels, torch::kFloat).view({1, levels, 1, 1}) -
                   torch::randint(0, levels, {2, 1, h, w}))
                          .abs() *
                      0.5;
    cost.index_put_({0, torch::indexing::Slice(0, 3), 0, 0}, -50.0f);  // a tie: the first wins
    const auto want = softArgmin(windowAroundMinimum(cost, window));
    const auto got = windowedSoftArgmin(cost, window);
    ASSERT_EQ(got.sizes(), want.sizes());
    EXPECT_TRUE(torch::equal(got, want))
        << levels << " levels, window " << window << ": max |diff| "
        << (got - want).abs().max().item<float>();
  }
  // With a cost variance (propagation): the mean has the same bits; the variance too without
  // level correlation, and within 1e-28 levels^2 of it with the shipped correlation (8 levels).
  for (const double corr : {0.0, 8.0}) {
    auto cost =
        torch::randn({1, 48, 4, 24}) * 2.0 + (torch::arange(48, torch::kFloat).view({1, 48, 1, 1}) -
                                              torch::randint(0, 48, {1, 1, 4, 24}))
                                                     .abs() *
                                                 0.4;
    const auto var = torch::rand({1, 48, 4, 24}) * 5.0;
    const auto [wm, wv] = softArgminMoments(windowAroundMinimum(cost, 3), var, corr);
    const auto [gm, gv] = windowedSoftArgminMoments(cost, var, 3, corr);
    EXPECT_TRUE(torch::equal(gm, wm)) << corr;
    if (corr == 0.0)
      EXPECT_TRUE(torch::equal(gv, wv));
    else
      EXPECT_LE((gv - wv).abs().max().item<float>(), 1e-28f);
    EXPECT_GT(wv.min().item<float>(), 1e-6f);  // variances the comparison can see
  }
  // A plane that is not a multiple of 8 takes the two calls, with the same result.
  const auto odd = torch::randn({1, 10, 3, 5});
  EXPECT_TRUE(torch::equal(windowedSoftArgmin(odd, 2), softArgmin(windowAroundMinimum(odd, 2))));
  // It can fail: the plain soft-argmin of a two-mode pixel is not the windowed one.
  EXPECT_FALSE(torch::equal(windowedSoftArgmin(odd, 1), softArgmin(odd)));
}

TEST(LowPassNyquist, DilatedByTwoRemovesAFourPeriodPattern) {
  auto x = torch::arange(32, torch::kFloat).view({1, 1, 32}).expand({1, 16, 32});
  const auto pattern =
      torch::where((x.remainder(4)) < 2, torch::ones_like(x), -torch::ones_like(x));
  const auto out = lowPassNyquist(3.0 + pattern, 2);
  using torch::indexing::Slice;
  EXPECT_LT((out.index({0, Slice(2, -2), Slice(2, -2)}) - 3.0).abs().max().item<float>(), 1e-5f);
}

TEST(LowPassNyquist, RemovesACheckerboardAndKeepsAPlane) {
  auto y = torch::arange(12, torch::kFloat).view({1, 12, 1}).expand({1, 12, 16});
  auto x = torch::arange(16, torch::kFloat).view({1, 1, 16}).expand({1, 12, 16});
  const auto plane = 0.5 * x + 0.25 * y + 3.0;
  const auto board =
      torch::where(((x + y).remainder(2)) == 0, torch::ones_like(x), -torch::ones_like(x));
  const auto out = lowPassNyquist(plane + 0.4 * board);
  using torch::indexing::Slice;
  const auto inner = Slice(1, -1);
  // Inside (away from the replicated edges) the checkerboard is gone and the plane is kept.
  EXPECT_LT(
      (out.index({0, inner, inner}) - plane.index({0, inner, inner})).abs().max().item<float>(),
      1e-5f);
  EXPECT_FALSE(lowPassNyquist(torch::Tensor()).defined());
}

cv::Mat randomImage(int w, int h, int seed) {
  cv::Mat m(h, w, CV_8UC3);
  cv::RNG rng(seed);
  rng.fill(m, cv::RNG::UNIFORM, 0, 255);
  return m;
}

TEST(HeadResolutionOutput, MapsAreTheNetworksOwnGridAndUpsampleToItsBilinearOutput) {
  auto model = StereoModel::load("random:probabilistic:tiny");
  const int hs = model->options().headScale();
  ASSERT_EQ(hs, 2);
  const cv::Mat left = randomImage(61, 37, 1), right = randomImage(61, 37, 2);
  model->prepare(left, right);
  cv::Mat d_full, v_full, d_head, v_head;
  model->predict(SampleDraw(5), d_full, v_full);
  EXPECT_DOUBLE_EQ(model->outputScale(), 1.0);
  model->setHeadResolutionOutput(true);
  EXPECT_DOUBLE_EQ(model->outputScale(), 0.5);
  model->predict(SampleDraw(5), d_head, v_head);
  ASSERT_EQ(d_full.size(), left.size());
  ASSERT_EQ(d_head.size(), cv::Size(31, 19));  // ceil(61 / 2) x ceil(37 / 2)
  // The network's bilinear upsampling of its head output is linear interpolation on the same
  // grid convention as upsampleMixture's with a ratio of 1/2.
  const DisparityMaps m{d_head, v_head, cv::Mat::zeros(d_head.size(), CV_32FC1)};
  const DisparityMaps up =
      upsampleMixture(m, left.size(), 1.0, UpsampleMethod::kBilinear, {}, {}, {}, {0.5, 0.5});
  double max_diff = 0;
  for (int y = 0; y < left.rows; ++y)
    for (int x = 0; x < left.cols; ++x)
      max_diff = std::max(max_diff, static_cast<double>(std::abs(up.disparity.at<float>(y, x) -
                                                                 d_full.at<float>(y, x))));
  EXPECT_LT(max_diff, 1e-3);
  // Propagation gives the same grid; the warm-up accepts it.
  cv::Mat pd, pa, pe;
  model->propagate(pd, pa, pe);
  EXPECT_EQ(pd.size(), d_head.size());
  EXPECT_EQ(pe.size(), d_head.size());
  EXPECT_NO_THROW(warmUpModel(*model));
}

// A stub at half resolution: disparity 3 and variance 1 everywhere on the half grid.
class HalfGridSource : public SampleSource {
 public:
  void prepare(const cv::Mat& l, const cv::Mat&) override {
    size_ = {(l.cols + 1) / 2, (l.rows + 1) / 2};
  }
  void predict(const SampleDraw&, cv::Mat& d, cv::Mat& v) const override {
    d = cv::Mat(size_, CV_32FC1, cv::Scalar(3.0f));
    v = cv::Mat(size_, CV_32FC1, cv::Scalar(1.0f));
  }
  bool stochastic() const override { return false; }
  double outputScale() const override { return 0.5; }

 private:
  cv::Size size_;
};

TEST(HeadResolutionOutput, EstimatorBringsTheCoarseGridToTheInputSize) {
  for (UpsampleMethod m : {UpsampleMethod::kBilinear, UpsampleMethod::kJointBilateral}) {
    SamplerOptions so;
    so.num_samples = 1;
    so.upsampling = m;
    StereoEstimator est(std::make_shared<HalfGridSource>(), so);
    const cv::Mat img = randomImage(41, 23, 3);
    const StereoEstimate e = est.estimate(img, img);
    ASSERT_EQ(e.disparity.size(), img.size());
    EXPECT_NEAR(e.disparity.at<float>(11, 20), 3.0f, 1e-5);  // network px = input px here
    EXPECT_NEAR(e.aleatoric_variance.at<float>(22, 40), 1.0f, 1e-5);
    // With the budget halving the pair, the half grid is a quarter of the input: x2 values.
    so.max_input_pixels = 1024;
    StereoEstimator half(std::make_shared<HalfGridSource>(), so);
    const cv::Mat big = randomImage(64, 64, 4);
    const StereoEstimate h = half.estimate(big, big);
    EXPECT_DOUBLE_EQ(h.scale, 0.5);
    ASSERT_EQ(h.disparity.size(), big.size());
    EXPECT_NEAR(h.disparity.at<float>(40, 40), 6.0f, 1e-5);
    EXPECT_NEAR(h.aleatoric_variance.at<float>(40, 40), 4.0f, 1e-4);
  }
}

TEST(SoftArgminWindowCheckpoint, RoundTripsAndRefusesOutOfRangeValues) {
  const fs::path dir = fs::temp_directory_path() / "bayes_softargmin_window_test";
  fs::create_directories(dir);
  torch::manual_seed(1);
  GcNet net(ModelOptions::tiny(Variant::kProbabilistic));
  net->eval();
  CheckpointMeta meta;
  meta.name = "window";
  meta.softargmin_window = 3;
  saveCheckpoint((dir / "w3.pt").string(), net, meta);
  EXPECT_EQ(loadCheckpoint((dir / "w3.pt").string()).meta.softargmin_window, 3);
  auto model = StereoModel::load((dir / "w3.pt").string());
  EXPECT_EQ(model->meta().softargmin_window, 3);
  EXPECT_THROW(model->setSoftArgminWindow(-1), ConfigError);
  EXPECT_THROW(model->setSoftArgminWindow(kMaxSoftArgminWindow + 1), ConfigError);
  meta.softargmin_window = kMaxSoftArgminWindow + 1;
  saveCheckpoint((dir / "bad.pt").string(), net, meta);
  EXPECT_THROW(loadCheckpoint((dir / "bad.pt").string()), ModelLoadError);
  // An older file without the field loads with the window off.
  meta.softargmin_window = 0;
  saveCheckpoint((dir / "w0.pt").string(), net, meta);
  EXPECT_EQ(loadCheckpoint((dir / "w0.pt").string()).meta.softargmin_window, 0);
  fs::remove_all(dir);
}

}  // namespace
}  // namespace bayes_stereo::core
