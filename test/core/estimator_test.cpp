#include "bayes_stereo/runtime/estimator.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <mutex>
#include <thread>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"

namespace bayes_stereo::core {
namespace {

// Stub network: prediction k (in the order seeds are handed out per index) is a constant map
// with disparity values_[k] and variance vars_[k]. Keyed by seed so it works from any thread.
class StubSource : public SampleSource {
 public:
  StubSource(std::vector<float> d, std::vector<float> v, std::uint64_t seed,
             bool antithetic = false)
      : d_(d), v_(v) {
    for (size_t i = 0; i < d.size(); ++i) draws_.push_back(sampleDraw(seed, i, antithetic));
  }
  void prepare(const cv::Mat& l, const cv::Mat&) override { size_ = l.size(); }
  void predict(const SampleDraw& draw, cv::Mat& d, cv::Mat& v) const override {
    const auto same = [&](const SampleDraw& x) {
      return x.seed == draw.seed && x.antithetic == draw.antithetic;
    };
    const size_t k = std::find_if(draws_.begin(), draws_.end(), same) - draws_.begin();
    if (k >= d_.size()) throw InputError("unexpected draw");
    d = cv::Mat(size_, CV_32FC1, cv::Scalar(d_[k]));
    v = cv::Mat(size_, CV_32FC1, cv::Scalar(v_[k]));
    ++calls;
  }
  bool stochastic() const override { return true; }
  mutable std::atomic<int> calls{0};

 private:
  std::vector<float> d_, v_;
  std::vector<SampleDraw> draws_;
  cv::Size size_;
};

cv::Mat grey(int w, int h, int value = 128) { return cv::Mat(h, w, CV_8UC1, cv::Scalar(value)); }

TEST(Estimator, Eq1AndEq2AgainstHandComputedValues) {
  // d = {1, 2, 6}: mean 3, epistemic = ((1-3)^2 + (2-3)^2 + (6-3)^2) / 3 = 14/3.
  // sigma^2 = {0.5, 1, 1.5}: aleatoric = 1. Total = 17/3.
  auto stub = std::make_shared<StubSource>(std::vector<float>{1, 2, 6},
                                           std::vector<float>{0.5f, 1.0f, 1.5f}, 7);
  SamplerOptions so;
  so.num_samples = 3;
  so.num_workers = 2;
  so.seed = 7;
  StereoEstimator est(stub, so);
  auto r = est.estimate(grey(5, 4), grey(5, 4));
  EXPECT_EQ(r.samples, 3);
  EXPECT_EQ(stub->calls.load(), 3);
  ASSERT_EQ(r.disparity.size(), cv::Size(5, 4));
  EXPECT_NEAR(r.disparity.at<float>(2, 3), 3.0f, 1e-6);
  EXPECT_NEAR(r.epistemic_variance.at<float>(0, 0), 14.0f / 3.0f, 1e-5);
  EXPECT_NEAR(r.aleatoric_variance.at<float>(3, 4), 1.0f, 1e-6);
  EXPECT_NEAR(r.variance.at<float>(1, 1), 17.0f / 3.0f, 1e-5);
}

TEST(Estimator, SingleSampleHasZeroEpistemic) {
  auto stub = std::make_shared<StubSource>(std::vector<float>{4}, std::vector<float>{2}, 0);
  SamplerOptions so;
  so.num_samples = 1;
  StereoEstimator est(stub, so);
  auto r = est.estimate(grey(3, 3), grey(3, 3));
  EXPECT_EQ(cv::countNonZero(r.epistemic_variance), 0);
  EXPECT_NEAR(r.aleatoric_variance.at<float>(0, 0), 2.0f, 1e-6);
}

TEST(Estimator, InputScaleRescalesDisparityToOriginalPixels) {
  auto stub = std::make_shared<StubSource>(std::vector<float>{4, 6}, std::vector<float>{1, 1}, 0);
  SamplerOptions so;
  so.num_samples = 2;
  so.input_scale = 0.5;
  StereoEstimator est(stub, so);
  auto r = est.estimate(grey(40, 20), grey(40, 20));
  ASSERT_EQ(r.disparity.size(), cv::Size(40, 20));
  // At half size the stub says 5 px mean: 10 px in the original; variances scale by 4.
  EXPECT_NEAR(r.disparity.at<float>(10, 10), 10.0f, 1e-5);
  EXPECT_NEAR(r.epistemic_variance.at<float>(10, 10), 4.0f, 1e-5);
  EXPECT_NEAR(r.aleatoric_variance.at<float>(10, 10), 4.0f, 1e-5);
}

TEST(Estimator, RejectsBadInputsWithClearErrors) {
  auto stub = std::make_shared<StubSource>(std::vector<float>{1}, std::vector<float>{1}, 0);
  SamplerOptions so;
  so.num_samples = 1;
  StereoEstimator est(stub, so);
  EXPECT_THROW(est.estimate(cv::Mat(), grey(3, 3)), InputError);
  try {
    est.estimate(grey(4, 3), grey(5, 3));
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("4x3 vs 5x3"), std::string::npos) << e.what();
  }
  EXPECT_THROW(est.estimate(cv::Mat(3, 3, CV_32FC1), cv::Mat(3, 3, CV_32FC1)), InputError);
  // A failing sample is reported (as the model's failure), and the estimator keeps
  // working afterwards.
  est.setNumSamples(2);  // the stub knows only sample 0
  EXPECT_THROW(est.estimate(grey(3, 3), grey(3, 3)), ModelError);
  est.setNumSamples(1);
  EXPECT_NO_THROW(est.estimate(grey(3, 3), grey(3, 3)));
  EXPECT_THROW(est.setNumSamples(0), ConfigError);
  SamplerOptions bad;
  bad.num_samples = 0;
  EXPECT_THROW(StereoEstimator(stub, bad), ConfigError);
}

// A textured pair (random noise shifted by 3 px) for the real tiny network.
std::pair<cv::Mat, cv::Mat> noisePair() {
  cv::Mat big(32, 72, CV_8UC3);
  cv::RNG rng(5);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  return {big(cv::Rect(3, 0, 64, 32)).clone(), big(cv::Rect(0, 0, 64, 32)).clone()};
}

StereoEstimate runTiny(const std::string& spec, int t, int w, std::uint64_t seed) {
  SamplerOptions so;
  so.num_samples = t;
  so.num_workers = w;
  so.seed = seed;
  StereoEstimator est(StereoModel::load(spec), so);
  auto [l, r] = noisePair();
  return est.estimate(l, r);
}

bool bitwiseEqual(const cv::Mat& a, const cv::Mat& b) {
  return a.size() == b.size() && a.type() == b.type() &&
         std::memcmp(a.data, b.data, a.total() * a.elemSize()) == 0;
}

TEST(Estimator, SameSeedIsBitwiseIdenticalWhateverTheWorkerCount) {
  const auto a = runTiny("random:probabilistic:tiny", 5, 1, 11);
  const auto b = runTiny("random:probabilistic:tiny", 5, 3, 11);
  EXPECT_TRUE(bitwiseEqual(a.disparity, b.disparity));
  EXPECT_TRUE(bitwiseEqual(a.epistemic_variance, b.epistemic_variance));
  EXPECT_TRUE(bitwiseEqual(a.aleatoric_variance, b.aleatoric_variance));
  // Every weight is re-sampled per sample: the predictions differ, so epistemic > 0.
  double mn, mx;
  cv::minMaxLoc(a.epistemic_variance, &mn, &mx);
  EXPECT_GE(mn, 0.0);
  EXPECT_GT(mx, 0.0);
  const auto c = runTiny("random:probabilistic:tiny", 5, 2, 12);
  EXPECT_FALSE(bitwiseEqual(a.disparity, c.disparity));
}

TEST(Estimator, DeterministicVariantsHaveExactlyZeroEpistemic) {
  for (const char* spec : {"random:gcnet:tiny", "random:gcnet_aleatoric:tiny"}) {
    const auto r = runTiny(spec, 8, 2, 0);
    EXPECT_EQ(r.samples, 1) << spec;  // identical predictions are run once
    EXPECT_EQ(cv::countNonZero(r.epistemic_variance), 0) << spec;
  }
  const auto g = runTiny("random:gcnet:tiny", 1, 1, 0);
  EXPECT_EQ(cv::countNonZero(g.aleatoric_variance), 0);
  const auto a = runTiny("random:gcnet_aleatoric:tiny", 1, 1, 0);
  EXPECT_GT(cv::countNonZero(a.aleatoric_variance), 0);
}

// Records which intra-op thread counts were set on the test's (the calling) thread.
class ThreadCountSource : public StubSource {
 public:
  ThreadCountSource() : StubSource({1, 2, 3, 4}, {1, 1, 1, 1}, 0) {}
  bool supportsPropagation() const override { return true; }
  void propagate(cv::Mat& d, cv::Mat& a, cv::Mat& e) const override {
    d = cv::Mat(2, 2, CV_32FC1, cv::Scalar(1));
    a = d.clone();
    e = d.clone();
  }
  void initWorkerThread(int threads) const override {
    std::lock_guard<std::mutex> lock(mutex_);
    if (std::this_thread::get_id() == caller) on_caller.push_back(threads);
  }
  std::thread::id caller = std::this_thread::get_id();
  mutable std::vector<int> on_caller;
  mutable std::mutex mutex_;
};

TEST(Estimator, CallerKeepsOneIntraOpThreadInMcModeAndAllOfThemInPropagation) {
  // In MC mode the workers own the cores: a caller with more threads leaves an OpenMP thread
  // busy-waiting beside them after its own parallel regions (docs/history/2026-12-speed-log.md).
  auto src = std::make_shared<ThreadCountSource>();
  SamplerOptions so;
  so.num_samples = 4;
  so.num_workers = 2;
  so.threads_per_worker = 3;
  StereoEstimator est(src, so);
  est.estimate(grey(2, 2), grey(2, 2));
  est.estimate(grey(2, 2), grey(2, 2));
  EXPECT_EQ(src->on_caller, std::vector<int>({1}));  // set once, not on every frame
  est.setUncertaintyMode(UncertaintyMode::kPropagation);
  est.estimate(grey(2, 2), grey(2, 2));
  EXPECT_EQ(src->on_caller, std::vector<int>({1, 6}));
  est.setUncertaintyMode(UncertaintyMode::kMonteCarlo);
  const auto r = est.estimate(grey(2, 2), grey(2, 2));
  EXPECT_EQ(src->on_caller, std::vector<int>({1, 6, 1}));
  EXPECT_NEAR(r.disparity.at<float>(0, 0), 2.5f, 1e-6);  // the four samples' mean
}

// StubSource whose prepare() "computed" SGBM hints over 32 px: a planted 5 px map where SGBM
// of the flat test pairs itself checks no pixel, so a fused 5 px can only come from it.
class PreparedSgbmSource : public StubSource {
 public:
  PreparedSgbmSource() : StubSource({4.0f}, {1.0f}, 0) {}
  void prepare(const cv::Mat& l, const cv::Mat& r) override {
    StubSource::prepare(l, r);
    planted_ = cv::Mat(l.size(), CV_32FC1, cv::Scalar(5.0f));
  }
  int disparityRange() const override { return 32; }
  cv::Mat preparedCheckedSgbm(int range) const override {
    asked.push_back(range);
    return range == 32 ? planted_ : cv::Mat();
  }
  mutable std::vector<int> asked;

 private:
  cv::Mat planted_;
};

TEST(Estimator, FusionAtTheInputsOwnSizeTakesThePreparedSgbmInsteadOfRunningItAgain) {
  auto src = std::make_shared<PreparedSgbmSource>();
  SamplerOptions so;
  so.num_samples = 1;
  so.sgbm_fusion.enabled = true;
  so.sgbm_fusion.measurement_variance = 0.25;
  StereoEstimator est(src, so);
  // At the input's size: every pixel is the Kalman update of N(4, 1) by the planted 5 px.
  const auto r = est.estimate(grey(64, 48), grey(64, 48));
  EXPECT_EQ(src->asked, std::vector<int>({32}));
  EXPECT_TRUE(r.fusion_reused_sgbm);
  EXPECT_EQ(r.fusion_sgbm_ms, 0.0);
  EXPECT_DOUBLE_EQ(r.fused_fraction, 1.0);
  EXPECT_EQ(r.fusion_levels, 32);
  const float k = 1.0f / 1.25f;
  EXPECT_FLOAT_EQ(r.disparity.at<float>(10, 20), 4.0f + k);
  EXPECT_FLOAT_EQ(r.aleatoric_variance.at<float>(47, 63), 1.0f - k);
  // Scaled by the budget, the fusion's SGBM is of the full-size pair, not the prepared one: it
  // runs (and finds nothing to check on a flat pair), and the source is not asked.
  auto budget = so;
  budget.max_input_pixels = 1536;
  const auto scaled = StereoEstimator(src, budget).estimate(grey(64, 48), grey(64, 48));
  EXPECT_EQ(src->asked, std::vector<int>({32}));
  EXPECT_LT(scaled.scale, 1.0);
  EXPECT_DOUBLE_EQ(scaled.fused_fraction, 0.0);
  EXPECT_GT(scaled.fusion_sgbm_ms, 0.0);
  EXPECT_LE(scaled.fusion_sgbm_ms, scaled.total_ms);
  // A BGRA pair is converted by the fusion, not by prepare(): not taken either.
  const cv::Mat bgra(48, 64, CV_8UC4, cv::Scalar(128, 128, 128, 255));
  const auto four = est.estimate(bgra, bgra);
  EXPECT_EQ(src->asked, std::vector<int>({32}));
  EXPECT_DOUBLE_EQ(four.fused_fraction, 0.0);
  EXPECT_FALSE(four.fusion_reused_sgbm);
  // With the reuse off the fusion runs its own SGBM at the input's size too.
  est.setSgbmFusionReuse(false);
  const auto own = est.estimate(grey(64, 48), grey(64, 48));
  EXPECT_EQ(src->asked, std::vector<int>({32}));
  EXPECT_FALSE(own.fusion_reused_sgbm);
  EXPECT_DOUBLE_EQ(own.fused_fraction, 0.0);
}

TEST(Estimator, SampleSeedsAreDistinct) {
  std::set<std::uint64_t> s;
  for (std::uint64_t seed = 0; seed < 4; ++seed)
    for (std::uint64_t i = 0; i < 256; ++i) s.insert(sampleSeed(seed, i));
  EXPECT_EQ(s.size(), 4u * 256u);
}

}  // namespace
}  // namespace bayes_stereo::core
