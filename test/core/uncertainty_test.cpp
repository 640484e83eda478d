// The units of every variance, Eq. 2 by Monte Carlo, calibration metrics, the post-hoc
// sigma scale and the depth sigma.
#include "bayes_stereo/runtime/uncertainty.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <random>

#include "bayes_stereo/lab/metrics.hpp"
#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "bayes_stereo/runtime/image_tensor.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

namespace fs = std::filesystem;

TEST(LaplaceUnits, AleatoricVarianceIsTheLaplaceVariance) {
  // s = log b: b = e^s, Laplace variance 2 b^2 = 2 e^{2s}.
  EXPECT_DOUBLE_EQ(aleatoricVarianceFromLogScale(0.0), 2.0);
  EXPECT_NEAR(aleatoricVarianceFromLogScale(std::log(4.0)), 32.0, 1e-12);  // b = 4 px: 32 px^2
  EXPECT_NEAR(aleatoricVarianceFromLogScale(-1.5), 2.0 * std::exp(-3.0), 1e-15);
  cv::Mat s = (cv::Mat_<float>(1, 3) << 0.0f, 0.5f, -2.0f), v;
  aleatoricVarianceFromLogScale(s, v);
  ASSERT_EQ(v.type(), CV_32FC1);
  EXPECT_NEAR(v.at<float>(0, 0), 2.0f, 1e-6);
  EXPECT_NEAR(v.at<float>(0, 1), 2.0 * std::exp(1.0), 1e-5);
  EXPECT_NEAR(v.at<float>(0, 2), 2.0 * std::exp(-4.0), 1e-7);
  EXPECT_THROW(aleatoricVarianceFromLogScale(cv::Mat(2, 2, CV_64FC1), v), InputError);
}

TEST(LaplaceUnits, LossMinimumIsTheLaplaceScale) {
  // The trained head: s minimises E[0.5 e^{-s} |r| + 0.5 s] at e^s = E|r|. For a Laplace(b)
  // residual E|r| = b, so the published variance at the optimum is 2 b^2 = Var(r).
  const double b = 3.0, mean_abs = b;
  double best_s = 0, best = 1e30;
  for (double s = -3; s < 4; s += 1e-4) {
    const double loss = 0.5 * std::exp(-s) * mean_abs + 0.5 * s;
    if (loss < best) best = loss, best_s = s;
  }
  EXPECT_NEAR(std::exp(best_s), b, 1e-3);
  EXPECT_NEAR(aleatoricVarianceFromLogScale(best_s), 2.0 * b * b, 0.01);
}

TEST(LaplaceUnits, LaplaceIntervals) {
  EXPECT_NEAR(laplaceCoverage(1.0), 1.0 - std::exp(-std::sqrt(2.0)), 1e-15);
  EXPECT_NEAR(laplaceCoverage(1.0), 0.7569, 1e-4);
  EXPECT_NEAR(laplaceCoverage(2.0), 0.9409, 1e-4);
  EXPECT_EQ(laplaceCoverage(0.0), 0.0);
  for (double p : {0.05, 0.5, 0.95}) EXPECT_NEAR(laplaceCoverage(laplaceHalfWidth(p)), p, 1e-12);
  EXPECT_THROW(laplaceHalfWidth(1.0), ConfigError);
  EXPECT_NEAR(laplaceScaleFromVariance(8.0), 2.0, 1e-15);
}

TEST(LaplaceUnits, DepthSigmaClosedForm) {
  // z = f T / d; |dz/dd| = f T / d^2 = z^2 / (f T). f = 500 px, T = 0.12 m, d = 20 px:
  // z = 3 m, sigma_d = 0.5 px -> sigma_z = 9 / 60 * 0.5 = 0.075 m.
  const double f = 500, t = 0.12, d = 20, z = f * t / d;
  EXPECT_NEAR(depthSigmaFromDisparitySigma(z, f, t, 0.5), 0.075, 1e-12);
  // Finite difference of z(d) agrees.
  const double h = 1e-4, dz = (f * t / (d - h) - f * t / (d + h)) / (2 * h);
  EXPECT_NEAR(depthSigmaFromDisparitySigma(z, f, t, 1.0), dz, 1e-6);
  // A negative baseline (right camera Tx sign) gives the same magnitude.
  EXPECT_NEAR(depthSigmaFromDisparitySigma(z, f, -t, 0.5), 0.075, 1e-12);
}

// Toy network with a known output distribution: each sample's disparity is mu + N(0, s^2)
// per pixel (a stream of the sample's seed), its aleatoric variance a known constant.
class GaussianSource : public SampleSource {
 public:
  GaussianSource(float mu, float s, float aleatoric, double variance_scale = 1.0)
      : mu_(mu), s_(s), a_(aleatoric), scale_(variance_scale) {}
  void prepare(const cv::Mat& l, const cv::Mat&) override { size_ = l.size(); }
  void predict(const SampleDraw& draw, cv::Mat& d, cv::Mat& v) const override {
    std::mt19937_64 rng(draw.seed);
    std::normal_distribution<float> n(0.0f, s_);
    const float sign = draw.antithetic ? -1.0f : 1.0f;  // mu -+ the same deviate
    d.create(size_, CV_32FC1);
    for (int y = 0; y < d.rows; ++y)
      for (int x = 0; x < d.cols; ++x) d.at<float>(y, x) = mu_ + sign * n(rng);
    v = cv::Mat(size_, CV_32FC1, cv::Scalar(a_));
  }
  bool stochastic() const override { return true; }
  double varianceScale() const override { return scale_; }

 private:
  float mu_, s_, a_;
  double scale_;
  cv::Size size_;
};

TEST(MonteCarloVariance, Eq2RecoversTheKnownVariancesAtLargeT) {
  // T = 4000 samples of N(7, 1.5^2): the sample variance has a relative std of sqrt(2 / T) =
  // 2.2% per pixel; averaged over 8x8 independent pixels 0.28%, far inside the 2% asked.
  auto src = std::make_shared<GaussianSource>(7.0f, 1.5f, 0.8f);
  SamplerOptions so;
  so.num_samples = 4000;
  so.num_workers = 2;
  so.seed = 11;
  StereoEstimator est(src, so);
  const cv::Mat img(8, 8, CV_8UC1, cv::Scalar(100));
  const StereoEstimate e = est.estimate(img, img);
  EXPECT_EQ(e.samples, 4000);
  const double epi = cv::mean(e.epistemic_variance)[0], ale = cv::mean(e.aleatoric_variance)[0];
  EXPECT_NEAR(epi / (1.5 * 1.5), 1.0, 0.02);
  EXPECT_NEAR(ale / 0.8, 1.0, 0.02);
  EXPECT_NEAR(cv::mean(e.variance)[0] / (1.5 * 1.5 + 0.8), 1.0, 0.02);
  EXPECT_NEAR(cv::mean(e.disparity)[0], 7.0, 0.02);
  // The estimate must be able to fail: it is not, e.g., the std or the unscaled 1/(T-1) form off
  // by more than the tolerance, and a wrong s is detected.
  EXPECT_GT(std::abs(epi / (1.4 * 1.4) - 1.0), 0.02);
}

TEST(Calibration, VarianceScaleMultipliesBothTerms) {
  // varianceScale 4 (sigma_scale 2): both published variances x4, the sum stays their sum.
  auto src = std::make_shared<GaussianSource>(3.0f, 1.0f, 0.5f, 4.0);
  auto raw = std::make_shared<GaussianSource>(3.0f, 1.0f, 0.5f, 1.0);
  SamplerOptions so;
  so.num_samples = 6;
  so.seed = 2;
  const cv::Mat img(4, 5, CV_8UC1, cv::Scalar(100));
  StereoEstimator a(src, so), b(raw, so);
  const auto ea = a.estimate(img, img), eb = b.estimate(img, img);
  EXPECT_NEAR(ea.aleatoric_variance.at<float>(1, 1), 4.0f * eb.aleatoric_variance.at<float>(1, 1),
              1e-6);
  EXPECT_NEAR(ea.epistemic_variance.at<float>(2, 3), 4.0f * eb.epistemic_variance.at<float>(2, 3),
              1e-5);
  EXPECT_NEAR(ea.variance.at<float>(0, 4),
              ea.aleatoric_variance.at<float>(0, 4) + ea.epistemic_variance.at<float>(0, 4), 1e-6);
  EXPECT_EQ(cv::norm(ea.disparity, eb.disparity, cv::NORM_INF), 0.0);
}

TEST(Calibration, StatsAgainstHandComputedValues) {
  // sigma 1 everywhere, errors {0.5, 1.0, 1.5, 3.0}: |e| <= 1 for 2 of 4, <= 2 for 3 of 4.
  // NLL with b = 1 / sqrt 2: ln(sqrt 2) + sqrt 2 |e|, mean = 0.34657 + 1.41421 * 1.5 = 2.46789.
  const std::vector<float> e{0.5f, 1.0f, 1.5f, 3.0f}, s(4, 1.0f);
  const auto c = calibrationStats(e, s);
  EXPECT_EQ(c.pixels, 4);
  EXPECT_DOUBLE_EQ(c.coverage1, 0.5);
  EXPECT_DOUBLE_EQ(c.coverage2, 0.75);
  EXPECT_NEAR(c.nominal1, 0.7569, 1e-4);
  EXPECT_NEAR(c.nominal2, 0.9409, 1e-4);
  EXPECT_NEAR(c.nll, 0.5 * std::log(2.0) + std::sqrt(2.0) * 1.5, 1e-9);
  // Scale 2 doubles every sigma: |e| <= 2 for 3 of 4, <= 4 for all.
  const auto c2 = calibrationStats(e, s, 2.0);
  EXPECT_DOUBLE_EQ(c2.coverage1, 0.75);
  EXPECT_DOUBLE_EQ(c2.coverage2, 1.0);
  // Zero sigma: never covered (unless the error is 0), NLL floored, finite.
  const auto c0 = calibrationStats({0.0f, 2.0f}, {0.0f, 0.0f});
  EXPECT_DOUBLE_EQ(c0.coverage1, 0.5);
  const double b0 = kNllSigmaFloor / std::sqrt(2.0);
  EXPECT_NEAR(c0.nll, std::log(2 * b0) + 1.0 / b0, 1e-9);
}

// |e| of Laplace residuals with variance sigma_i^2 (sigma_i varying over pixels).
void laplaceErrors(size_t n, std::vector<float>& abs_error, std::vector<float>& sigma) {
  std::mt19937_64 rng(5);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (size_t i = 0; i < n; ++i) {
    const double sg = 0.5 + 3.0 * u(rng);
    const double b = sg / std::sqrt(2.0);
    abs_error.push_back(static_cast<float>(-b * std::log1p(-u(rng))));  // |Laplace| = Exp(1/b)
    sigma.push_back(static_cast<float>(sg));
  }
}

TEST(Calibration, CalibratedLaplaceSigmaMeetsNominalAndFitsFindTheScale) {
  std::vector<float> e, s;
  laplaceErrors(200000, e, s);
  const auto c = calibrationStats(e, s);
  EXPECT_NEAR(c.coverage1, c.nominal1, 0.005);
  EXPECT_NEAR(c.coverage2, c.nominal2, 0.005);
  EXPECT_LT(c.mean_abs_coverage_error, 0.005);
  const auto r = reliabilityCurve(e, s);
  ASSERT_EQ(r.nominal.size(), 19u);
  EXPECT_NEAR(r.nominal.front(), 0.05, 1e-12);
  EXPECT_NEAR(r.nominal.back(), 0.95, 1e-12);
  for (size_t i = 0; i < r.nominal.size(); ++i) EXPECT_NEAR(r.observed[i], r.nominal[i], 0.006);
  // Sigma reported 2x too small: both fits find c ~ 2, and the scaled stats are calibrated.
  std::vector<float> half(s.size());
  for (size_t i = 0; i < s.size(); ++i) half[i] = 0.5f * s[i];
  const auto bad = calibrationStats(e, half);
  EXPECT_LT(bad.coverage1, 0.6);
  for (auto obj : {CalibrationObjective::kNll, CalibrationObjective::kCoverage}) {
    const double k = fitSigmaScale(e, half, obj);
    EXPECT_NEAR(k, 2.0, 0.03);
    EXPECT_NEAR(calibrationStats(e, half, k).coverage1, c.nominal1, 0.01);
  }
  // The NLL is smallest at the true scale.
  EXPECT_LT(calibrationStats(e, half, 2.0).nll, calibrationStats(e, half, 1.6).nll);
  EXPECT_LT(calibrationStats(e, half, 2.0).nll, calibrationStats(e, half, 2.5).nll);
}

TEST(Calibration, BadInputsThrow) {
  EXPECT_THROW(calibrationStats({}, {}), InputError);
  EXPECT_THROW(calibrationStats({1.0f}, {1.0f, 2.0f}), InputError);
  EXPECT_THROW(calibrationStats({1.0f}, {1.0f}, 0.0), ConfigError);
  EXPECT_THROW(reliabilityCurve({1.0f}, {1.0f}, -1.0), ConfigError);
}

class CalibratedCheckpoint : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::temp_directory_path() /
           ("bayes_calib_" + std::to_string(::testing::UnitTest::GetInstance()->random_seed()) +
            "_" + ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

TEST_F(CalibratedCheckpoint, SigmaScaleRoundTripsAndDefaultsToOne) {
  torch::manual_seed(3);
  GcNet net(ModelOptions::tiny(Variant::kGcNetAleatoric));
  net->eval();
  CheckpointMeta meta;
  meta.name = "t";
  meta.sigma_scale = 1.7;
  saveCheckpoint(path("scaled.pt"), net, meta);
  EXPECT_DOUBLE_EQ(loadCheckpoint(path("scaled.pt")).meta.sigma_scale, 1.7);
  auto m = StereoModel::load(path("scaled.pt"));
  EXPECT_DOUBLE_EQ(m->varianceScale(), 1.7 * 1.7);
  m->setSigmaScale(0.5);
  EXPECT_DOUBLE_EQ(m->varianceScale(), 0.25);
  EXPECT_THROW(m->setSigmaScale(0.0), ConfigError);
  EXPECT_THROW(m->setSigmaScale(std::nan("")), ConfigError);

  // A checkpoint written before calibration existed (no sigma_scale key) loads with 1; a bad
  // value is refused.
  for (const std::string& extra : {std::string(), std::string("-1"), std::string("0")}) {
    nlohmann::json j = nlohmann::json::object();
    if (!extra.empty()) j["sigma_scale"] = std::stod(extra);
    const std::string p = path("old" + extra + ".pt");
    test::saveCheckpointWithMeta(p, net, j);
    if (extra.empty()) {
      EXPECT_DOUBLE_EQ(loadCheckpoint(p).meta.sigma_scale, 1.0);
      EXPECT_DOUBLE_EQ(StereoModel::load(p)->varianceScale(), 1.0);
    } else {
      EXPECT_THROW(loadCheckpoint(p), ModelLoadError) << extra;
    }
  }
}

TEST_F(CalibratedCheckpoint, ModelPublishesTheLaplaceVarianceOfItsHead) {
  // End to end on a saved network (an "old" checkpoint: the head's output is unchanged, only its
  // reading): StereoModel::predict's variance = 2 e^{2s} of the network's own s.
  torch::manual_seed(4);
  GcNet net(ModelOptions::tiny(Variant::kGcNetAleatoric));
  net->eval();
  CheckpointMeta meta;
  meta.name = "units";
  saveCheckpoint(path("units.pt"), net, meta);
  auto model = StereoModel::load(path("units.pt"));
  cv::Mat left(32, 64, CV_8UC3), right(32, 64, CV_8UC3);
  cv::randu(left, 0, 255);
  cv::randu(right, 0, 255);
  model->prepare(left, right);
  cv::Mat d, v;
  model->predict(0, d, v);
  auto loaded = loadCheckpoint(path("units.pt"));
  torch::NoGradGuard ng;
  SampleContext ctx;
  const auto out = loaded.net->forward(imageToTensor(left, loaded.options.sizeMultiple()),
                                       imageToTensor(right, loaded.options.sizeMultiple()), ctx);
  const auto s = out.log_var.index({0}).contiguous();
  int checked = 0;
  for (int y = 0; y < 32; y += 7)
    for (int x = 0; x < 64; x += 9) {
      const double sv = s.index({y, x}).item<double>();
      EXPECT_NEAR(v.at<float>(y, x), 2.0 * std::exp(2.0 * sv), 1e-5 * (1 + v.at<float>(y, x)));
      ++checked;
    }
  EXPECT_GT(checked, 10);
}

}  // namespace
}  // namespace bayes_stereo::core
