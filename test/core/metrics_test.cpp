// Evaluation metrics: error table, sparsification, SGBM baseline helpers.
#include "bayes_stereo/lab/metrics.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <nlohmann/json.hpp>
#include <random>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/uncertainty.hpp"

namespace bayes_stereo::core {
namespace {

// 2x3 map. GT = 10 everywhere except one unknown (mask 0) pixel; errors 0, 0.5, 2, 4, 6.
class TinyMap : public ::testing::Test {
 protected:
  void SetUp() override {
    gt_ = cv::Mat(2, 3, CV_32FC1, cv::Scalar(10.0f));
    disp_ = (cv::Mat_<float>(2, 3) << 10.0f, 10.5f, 8.0f, 14.0f, 16.0f, 99.0f);
    mask_ = (cv::Mat_<uchar>(2, 3) << 255, 255, 255, 255, 255, 0);
    ale_ = (cv::Mat_<float>(2, 3) << 1.0f, 4.0f, 9.0f, 16.0f, 25.0f, 100.0f);  // sigma 1..5
    epi_ = (cv::Mat_<float>(2, 3) << 0.0f, 0.0f, 16.0f, 0.0f, 0.0f, 0.0f);
  }
  cv::Mat gt_, disp_, mask_, ale_, epi_;
};

TEST_F(TinyMap, BadKMaeRmseAndSigmasMatchHandComputedValues) {
  ErrorAccumulator acc;
  acc.add(disp_, gt_, mask_, cv::Mat(), ale_, epi_);
  const ErrorStats s = acc.stats();
  EXPECT_EQ(s.pixels, 5);
  EXPECT_EQ(s.mask_pixels, 5);
  EXPECT_DOUBLE_EQ(s.density(), 1.0);
  EXPECT_NEAR(s.bad1, 60.0, 1e-9);  // 2, 4, 6
  EXPECT_NEAR(s.bad3, 40.0, 1e-9);  // 4, 6
  EXPECT_NEAR(s.bad5, 20.0, 1e-9);  // 6
  EXPECT_NEAR(s.mae, (0 + 0.5 + 2 + 4 + 6) / 5.0, 1e-6);
  EXPECT_NEAR(s.rmse, std::sqrt((0 + 0.25 + 4 + 16 + 36) / 5.0), 1e-6);
  EXPECT_NEAR(s.mean_sigma_aleatoric, 3.0, 1e-6);              // (1+2+3+4+5)/5
  EXPECT_NEAR(s.mean_sigma_epistemic, 4.0 / 5.0, 1e-6);        // one pixel with sigma 4
  EXPECT_NEAR(acc.sigmaCombined()[2], std::sqrt(25.0), 1e-6);  // sqrt(9 + 16)
}

TEST_F(TinyMap, InvalidPredictionsCountInTheMaskButNotInTheErrors) {
  const cv::Mat valid = (cv::Mat_<uchar>(2, 3) << 255, 255, 255, 0, 0, 255);
  ErrorAccumulator acc;
  acc.add(disp_, gt_, mask_, valid);
  const ErrorStats s = acc.stats();
  EXPECT_EQ(s.pixels, 3);
  EXPECT_EQ(s.mask_pixels, 5);
  EXPECT_NEAR(s.density(), 0.6, 1e-12);
  EXPECT_NEAR(s.bad1, 100.0 / 3.0, 1e-9);
  EXPECT_NEAR(s.bad3, 0.0, 1e-12);
  EXPECT_DOUBLE_EQ(s.mean_sigma_aleatoric, 0.0);  // no variance given
}

TEST_F(TinyMap, PoolsPixelsOfSeveralPairs) {
  ErrorAccumulator acc;
  acc.add(disp_, gt_, mask_);
  acc.add(gt_, gt_, mask_);  // a perfect pair
  EXPECT_EQ(acc.stats().pixels, 10);
  EXPECT_NEAR(acc.stats().bad3, 20.0, 1e-9);
}

TEST_F(TinyMap, SizeOrTypeMismatchThrowsInputError) {
  ErrorAccumulator acc;
  EXPECT_THROW(acc.add(disp_(cv::Rect(0, 0, 2, 2)).clone(), gt_, mask_), InputError);
  cv::Mat m32;
  mask_.convertTo(m32, CV_32F);
  EXPECT_THROW(acc.add(disp_, gt_, m32), InputError);
}

// Errors: a fraction eps = 0.3 of 10000 pixels are > 3 px.
std::vector<float> errorsWithRate(int n, double eps, std::mt19937_64& rng) {
  std::vector<float> e(n);
  std::uniform_real_distribution<float> good(0.0f, 2.9f), bad(3.1f, 20.0f);
  for (int i = 0; i < n; ++i) e[i] = i < eps * n ? bad(rng) : good(rng);
  std::shuffle(e.begin(), e.end(), rng);
  return e;
}

TEST(Sparsification, PerfectSigmaReachesTheClosedFormOptimum) {
  std::mt19937_64 rng(7);
  const std::vector<float> e = errorsWithRate(10000, 0.3, rng);
  const double opt = 0.3 + 0.7 * std::log(0.7);  // 0.05033
  EXPECT_NEAR(optimalBadAuc(0.3), opt, 1e-12);
  // sigma = error orders pixels exactly like the oracle. Tolerance: discretisation at 100 steps.
  const SparsificationCurve c = sparsify(e, e, SparsifyMetric::kBad3, 100);
  EXPECT_NEAR(c.auc, opt, 2e-3);
  EXPECT_NEAR(oracleSparsify(e, SparsifyMetric::kBad3).auc, opt, 2e-3);
  ASSERT_EQ(c.density.size(), 100u);
  EXPECT_DOUBLE_EQ(c.density.front(), 1.0);
  EXPECT_NEAR(c.value.front(), 0.3, 1e-12);  // nothing removed: the overall rate
  EXPECT_DOUBLE_EQ(c.value.back(), 0.0);     // the 1 % most certain are all good
}

TEST(Sparsification, RandomAndConstantSigmaGiveTheOverallRate) {
  std::mt19937_64 rng(11);
  const std::vector<float> e = errorsWithRate(20000, 0.25, rng);
  std::vector<float> random_sigma(e.size()), constant(e.size(), 1.0f);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  for (float& s : random_sigma) s = u(rng);
  // Tolerance: the rate of random subsets of >= 200 pixels; the AUC averages 100 of them.
  EXPECT_NEAR(sparsify(e, random_sigma, SparsifyMetric::kBad3).auc, 0.25, 0.02);
  EXPECT_NEAR(sparsify(e, constant, SparsifyMetric::kBad3).auc, 0.25, 0.02);
}

TEST(Sparsification, MaeCurveOfOracleIsMonotoneAndAnticorrelatedSigmaIsWorse) {
  const std::vector<float> e = {0.f, 1.f, 2.f, 3.f, 4.f, 5.f, 6.f, 7.f, 8.f, 9.f};
  const SparsificationCurve o = oracleSparsify(e, SparsifyMetric::kMae, 10);
  EXPECT_NEAR(o.value.front(), 4.5, 1e-12);
  EXPECT_NEAR(o.value.back(), 0.0, 1e-12);  // density 0.1: the smallest error only
  for (size_t i = 1; i < o.value.size(); ++i) EXPECT_LE(o.value[i], o.value[i - 1]);
  std::vector<float> inverse(e.rbegin(), e.rend());  // most certain = largest error
  const SparsificationCurve w = sparsify(e, inverse, SparsifyMetric::kMae, 10);
  EXPECT_NEAR(w.value.back(), 9.0, 1e-12);
  EXPECT_GT(w.auc, o.auc);
}

TEST(Sparsification, BadRateAtDensityKeepsTheMostCertainPixels) {
  const std::vector<float> e = {5.f, 0.f, 4.f, 1.f};
  const std::vector<float> s = {0.9f, 0.1f, 0.2f, 0.3f};  // keep order: 0, 4, 1, 5
  EXPECT_DOUBLE_EQ(badRateAtDensity(e, s, 0.5), 0.5);
  EXPECT_DOUBLE_EQ(badRateAtDensity(e, s, 0.25), 0.0);
  EXPECT_DOUBLE_EQ(badRateAtDensity(e, s, 1.0), 0.5);
}

TEST(Sparsification, BadArgumentsThrow) {
  EXPECT_THROW(sparsify({}, {}, SparsifyMetric::kBad3), InputError);
  EXPECT_THROW(sparsify({1.f}, {1.f, 2.f}, SparsifyMetric::kBad3), InputError);
  EXPECT_THROW(sparsify({1.f}, {1.f}, SparsifyMetric::kBad3, 0), ConfigError);
  EXPECT_THROW(optimalBadAuc(1.5), ConfigError);
  EXPECT_THROW(badRateAtDensity({1.f}, {1.f}, 0.0), ConfigError);
  EXPECT_DOUBLE_EQ(optimalBadAuc(0.0), 0.0);
  EXPECT_DOUBLE_EQ(optimalBadAuc(1.0), 1.0);
}

// The ratio a perfectly calibrated sigma of the same sharpness would reach.
TEST(CalibratedSparsification, TwoSigmaGroupsMatchTheClosedForm) {
  // Half the pixels at sigma 1, half at 4: P(|e| > 3) = e^{-3 sqrt 2 / sigma} under the Laplace.
  std::vector<float> s(1000, 1.0f);
  s.resize(2000, 4.0f);
  const double p1 = std::exp(-3.0 * std::sqrt(2.0) / 1.0),
               p4 = std::exp(-3.0 * std::sqrt(2.0) / 4.0);
  const ExpectedSparsification x = calibratedSparsify(s, 3.0, 2);
  ASSERT_EQ(x.curve.value.size(), 2u);
  EXPECT_NEAR(x.curve.value[0], 0.5 * (p1 + p4), 1e-12);  // density 1: everything
  EXPECT_NEAR(x.curve.value[1], p1, 1e-12);               // density 0.5: the sigma-1 half kept
  const double auc = 0.5 * (x.curve.value[0] + x.curve.value[1]) * 0.5 + x.curve.value[1] * 0.5;
  EXPECT_NEAR(x.curve.auc, auc, 1e-12);
  EXPECT_NEAR(x.eps, 0.5 * (p1 + p4), 1e-12);
  EXPECT_NEAR(x.ratio, auc / optimalBadAuc(0.5 * (p1 + p4)), 1e-12);
}

TEST(CalibratedSparsification, AgreesWithErrorsDrawnFromTheStatedLaplace) {
  // Errors drawn from Laplace(b = sigma / sqrt 2): the realised curve must match the expected
  // one. Tolerance: >= 2,000 pixels per kept subset, rate std <= 0.011, averaged over 100.
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<float> u(0.3f, 8.0f);
  std::exponential_distribution<double> ex(1.0);
  std::vector<float> s(200000), e(s.size());
  for (size_t i = 0; i < s.size(); ++i) {
    s[i] = u(rng);
    e[i] = static_cast<float>(ex(rng) * s[i] / std::sqrt(2.0));  // |Laplace| = exponential(b)
  }
  const ExpectedSparsification x = calibratedSparsify(s);
  const SparsificationCurve real = sparsify(e, s, SparsifyMetric::kBad3);
  EXPECT_NEAR(x.curve.auc, real.auc, 3e-3);
  double rate = 0.0;
  for (float v : e) rate += v > 3.0f;
  EXPECT_NEAR(x.eps, rate / e.size(), 3e-3);
  // Sorting by a calibrated sigma still misses the optimum: the error is random given sigma.
  EXPECT_GT(x.ratio, 1.2);
  EXPECT_NEAR(x.ratio, real.auc / optimalBadAuc(rate / e.size()), 0.05);
}

TEST(CalibratedSparsification, ConstantOrZeroSigmaAndBadArguments) {
  const std::vector<float> c(500, 2.0f);
  const double p = std::exp(-1.5 * std::sqrt(2.0));
  const ExpectedSparsification x = calibratedSparsify(c);
  for (double v : x.curve.value) EXPECT_NEAR(v, p, 1e-12);  // nothing to sort: a flat curve
  EXPECT_NEAR(x.ratio, p / optimalBadAuc(p), 1e-9);
  const ExpectedSparsification z = calibratedSparsify(std::vector<float>(10, 0.0f));
  EXPECT_DOUBLE_EQ(z.eps, 0.0);  // sigma 0: never off by more than 3 px under its own claim
  EXPECT_DOUBLE_EQ(z.ratio, 0.0);
  EXPECT_THROW(calibratedSparsify({}), InputError);
  EXPECT_THROW(calibratedSparsify({1.f}, 3.0, 0), ConfigError);
  EXPECT_THROW(calibratedSparsify({1.f}, 0.0), ConfigError);
  EXPECT_THROW(calibratedSparsify({1.f}, std::nan("")), ConfigError);
}

TEST(Sgbm, FillFromLeftCopiesTheLeftNeighbourAndTheFirstValidAtRowStart) {
  const cv::Mat d = (cv::Mat_<float>(3, 5) << 0, 2, 0, 0, 5,  //
                     7, 0, 8, 0, 0,                           //
                     1, 1, 1, 1, 1);
  const cv::Mat v = (cv::Mat_<uchar>(3, 5) << 0, 255, 0, 0, 255,  //
                     255, 0, 255, 0, 0,                           //
                     0, 0, 0, 0, 0);
  const cv::Mat f = fillFromLeft(d, v);
  const cv::Mat expected = (cv::Mat_<float>(3, 5) << 2, 2, 2, 2, 5,  //
                            7, 7, 8, 8, 8,                           //
                            0, 0, 0, 0, 0);
  EXPECT_EQ(cv::norm(f, expected, cv::NORM_INF), 0.0);
  EXPECT_THROW(fillFromLeft(d, v(cv::Rect(0, 0, 4, 3)).clone()), InputError);
}

TEST(Sgbm, RecoversAConstantShiftOfATexture) {
  cv::Mat big(48, 112, CV_8UC3);
  cv::RNG rng(3);
  rng.fill(big, cv::RNG::UNIFORM, 0, 255);
  // left(x) = big(x), right(x) = big(x + 8): x_right = x_left - 8.
  const cv::Mat left = big(cv::Rect(0, 0, 104, 48)).clone(), right = big(cv::Rect(8, 0, 104, 48));
  SgbmOptions o;
  o.num_disparities = 16;
  const SgbmResult r = runSgbm(left, right.clone(), o);
  ASSERT_EQ(r.disparity.size(), left.size());
  EXPECT_GT(r.ms, 0.0);
  // Columns x < numDisparities have no full search range: invalid.
  EXPECT_EQ(r.valid.at<uchar>(20, 2), 0);
  // {valid, within 1 px of 8} over rows 5..42 of columns [x0, x1).
  const auto count = [](const SgbmResult& s, int x0, int x1) {
    int valid = 0, good = 0;
    for (int y = 5; y < 43; ++y)
      for (int x = x0; x < x1; ++x)
        if (s.valid.at<uchar>(y, x)) ++valid, good += std::abs(s.disparity.at<float>(y, x) - 8) < 1;
    return std::pair<int, int>{valid, good};
  };
  const auto [valid, good] = count(r, 24, 100);
  EXPECT_GT(valid, 0.9 * 38 * 76);
  EXPECT_GT(good, 0.95 * valid);
  o.num_disparities = 20;
  EXPECT_THROW(runSgbm(left, right.clone(), o), ConfigError);
  // Left-padded (as the hints): the columns whose match is in view (x >= 8) get disparities too.
  o.num_disparities = 16;
  o.pad_left = true;
  const SgbmResult p = runSgbm(left, right.clone(), o);
  ASSERT_EQ(p.disparity.size(), left.size());
  const auto [pvalid, pgood] = count(p, 10, 16);
  EXPECT_GT(pvalid, 0.9 * 38 * 6);
  EXPECT_GT(pgood, 0.95 * pvalid);
}

TEST(CalibrationJson, NamesEveryFieldOfTheStats) {
  CalibrationStats c;
  c.coverage1 = 0.7;
  c.coverage2 = 0.9;
  c.nominal1 = laplaceCoverage(1.0);
  c.nominal2 = laplaceCoverage(2.0);
  c.nll = 1.25;
  c.mean_abs_coverage_error = 0.03;
  const nlohmann::json j = calibrationJson(c);
  EXPECT_EQ(j.size(), 6u);  // pixels is not written
  EXPECT_DOUBLE_EQ(j.at("coverage_1sigma").get<double>(), 0.7);
  EXPECT_DOUBLE_EQ(j.at("coverage_2sigma").get<double>(), 0.9);
  EXPECT_DOUBLE_EQ(j.at("nominal_1sigma").get<double>(), c.nominal1);
  EXPECT_DOUBLE_EQ(j.at("nominal_2sigma").get<double>(), c.nominal2);
  EXPECT_DOUBLE_EQ(j.at("nll").get<double>(), 1.25);
  EXPECT_DOUBLE_EQ(j.at("mean_abs_coverage_error").get<double>(), 0.03);
}

}  // namespace
}  // namespace bayes_stereo::core
