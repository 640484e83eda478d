#include "bayes_stereo/runtime/upsampling.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "bayes_stereo/runtime/cpu_features.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/estimator.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

DisparityMaps randomMaps(cv::Size s, std::uint64_t seed) {
  DisparityMaps m{cv::Mat(s, CV_32FC1), cv::Mat(s, CV_32FC1), cv::Mat(s, CV_32FC1)};
  cv::RNG rng(seed);
  rng.fill(m.disparity, cv::RNG::UNIFORM, 5.0, 40.0);  // a jumpy map: large mixing spreads
  rng.fill(m.aleatoric_variance, cv::RNG::UNIFORM, 0.1, 4.0);
  rng.fill(m.epistemic_variance, cv::RNG::UNIFORM, 0.0, 2.0);
  return m;
}

struct Tap {
  int x, y;
  double w;
};

// OpenCV's INTER_LINEAR taps of output coordinate i (of n) on a grid of nc (upsampling).
std::vector<std::pair<int, double>> linearTaps(int i, int n, int nc) {
  const double u = (i + 0.5) * nc / n - 0.5;
  int i0 = static_cast<int>(std::floor(u));
  double f = u - i0;
  if (i0 < 0) i0 = 0, f = 0;
  if (i0 >= nc - 1) i0 = nc - 1, f = 0;
  return {{i0, 1 - f}, {std::min(i0 + 1, nc - 1), f}};
}

// Monte-Carlo of the mixture at one pixel: pick a coarse pixel by the weights, then a value
// from a Gaussian with its disparity and total variance; the sample mean and variance.
std::pair<double, double> monteCarloMixture(const DisparityMaps& c, const std::vector<Tap>& taps,
                                            int draws, std::uint64_t seed) {
  std::vector<double> w;
  for (const auto& t : taps) w.push_back(t.w);
  std::mt19937_64 gen(seed);
  std::discrete_distribution<int> pick(w.begin(), w.end());
  std::normal_distribution<double> z;
  double s = 0, s2 = 0;
  for (int i = 0; i < draws; ++i) {
    const Tap& t = taps[pick(gen)];
    const double var =
        c.aleatoric_variance.at<float>(t.y, t.x) + c.epistemic_variance.at<float>(t.y, t.x);
    const double v = c.disparity.at<float>(t.y, t.x) + std::sqrt(var) * z(gen);
    s += v, s2 += v * v;
  }
  const double mean = s / draws;
  return {mean, s2 / draws - mean * mean};
}

TEST(UpsampleMixture, BilinearVarianceIsTheMixtureVarianceOfMonteCarloDraws) {
  const DisparityMaps c = randomMaps({10, 8}, 1);
  const cv::Size full(25, 19);
  const double factor = 2.5;
  const DisparityMaps u = upsampleMixture(c, full, factor, UpsampleMethod::kBilinear);
  ASSERT_EQ(u.disparity.size(), full);
  for (const cv::Point p : {cv::Point(7, 5), cv::Point(12, 9), cv::Point(0, 0), cv::Point(24, 3)}) {
    std::vector<Tap> taps;
    for (const auto& [ty, wy] : linearTaps(p.y, full.height, c.disparity.rows))
      for (const auto& [tx, wx] : linearTaps(p.x, full.width, c.disparity.cols))
        if (wx * wy > 0) taps.push_back({tx, ty, wx * wy});
    const auto [mean, var] = monteCarloMixture(c, taps, 400000, 7);
    const double total = u.aleatoric_variance.at<float>(p) + u.epistemic_variance.at<float>(p);
    EXPECT_NEAR(u.disparity.at<float>(p), factor * mean, 0.02 * factor) << p;
    EXPECT_NEAR(total, factor * factor * var, 0.02 * factor * factor * var) << p;
    // The epistemic part is the weighted mean of the epistemic variances.
    double e = 0;
    for (const auto& t : taps) e += t.w * c.epistemic_variance.at<float>(t.y, t.x);
    EXPECT_NEAR(u.epistemic_variance.at<float>(p), factor * factor * e, 1e-4) << p;
  }
}

// The minmod slope of `d` at (x, y) along x or y, as documented.
float minmod(const cv::Mat& d, int x, int y, bool along_x) {
  const int x0 = along_x ? std::max(x - 1, 0) : x, x1 = along_x ? std::min(x + 1, d.cols - 1) : x;
  const int y0 = along_x ? y : std::max(y - 1, 0), y1 = along_x ? y : std::min(y + 1, d.rows - 1);
  const float a = d.at<float>(y, x) - d.at<float>(y0, x0),
              b = d.at<float>(y1, x1) - d.at<float>(y, x);
  if ((along_x ? x : y) == 0) return b;  // a border: its one difference
  if ((along_x ? x == d.cols - 1 : y == d.rows - 1)) return a;
  if (a * b <= 0) return 0.0f;
  return std::abs(a) < std::abs(b) ? a : b;
}

TEST(UpsampleMixture, JointBilateralVarianceIsTheMixtureVarianceOfMonteCarloDraws) {
  const DisparityMaps c = randomMaps({12, 9}, 2);
  const cv::Size full(30, 22);
  cv::Mat guide_c(c.disparity.size(), CV_8UC3), guide_f(full, CV_8UC3);
  cv::RNG rng(3);
  rng.fill(guide_c, cv::RNG::UNIFORM, 0, 60);
  rng.fill(guide_f, cv::RNG::UNIFORM, 0, 60);
  JointBilateralOptions o;
  o.sigma_space = 0.8;
  o.sigma_colour = 20.0;
  const DisparityMaps u =
      upsampleMixture(c, full, 2.0, UpsampleMethod::kJointBilateral, guide_f, guide_c, o);
  for (const cv::Point p : {cv::Point(9, 7), cv::Point(0, 21), cv::Point(17, 4)}) {
    // The weights as documented: the 4x4 coarse neighbours, spatial x range Gaussian.
    std::vector<Tap> taps;
    const double ux = (p.x + 0.5) * c.disparity.cols / full.width - 0.5;
    const double uy = (p.y + 0.5) * c.disparity.rows / full.height - 0.5;
    for (int j = 0; j < 4; ++j)
      for (int i = 0; i < 4; ++i) {
        const int gx = static_cast<int>(std::floor(ux)) - 1 + i;
        const int gy = static_cast<int>(std::floor(uy)) - 1 + j;
        const int qx = std::clamp(gx, 0, c.disparity.cols - 1);
        const int qy = std::clamp(gy, 0, c.disparity.rows - 1);
        const cv::Vec3b a = guide_f.at<cv::Vec3b>(p), b = guide_c.at<cv::Vec3b>(qy, qx);
        const double l1 = std::abs(a[0] - b[0]) + std::abs(a[1] - b[1]) + std::abs(a[2] - b[2]);
        const double ds = ((ux - gx) * (ux - gx) + (uy - gy) * (uy - gy)) / (0.8 * 0.8);
        const double r = std::max(std::exp(-0.5 * (l1 / 20.0) * (l1 / 20.0)), 1e-6);
        taps.push_back({qx, qy, std::exp(-0.5 * ds) * r});
      }
    // Each component's mean: the neighbour's disparity extrapolated along its minmod slopes.
    std::vector<Tap> ext_taps;
    cv::Mat means(1, static_cast<int>(taps.size()), CV_32FC1), vars(1, means.cols, CV_32FC1);
    for (size_t k = 0; k < taps.size(); ++k) {
      const Tap& t = taps[k];
      means.at<float>(0, static_cast<int>(k)) = c.disparity.at<float>(t.y, t.x) +
                                                minmod(c.disparity, t.x, t.y, true) * (ux - t.x) +
                                                minmod(c.disparity, t.x, t.y, false) * (uy - t.y);
      vars.at<float>(0, static_cast<int>(k)) =
          c.aleatoric_variance.at<float>(t.y, t.x) + c.epistemic_variance.at<float>(t.y, t.x);
      ext_taps.push_back({static_cast<int>(k), 0, t.w});
    }
    const DisparityMaps comp{means, vars, cv::Mat::zeros(means.size(), CV_32FC1)};
    const auto [mean, var] = monteCarloMixture(comp, ext_taps, 400000, 11);
    const double total = u.aleatoric_variance.at<float>(p) + u.epistemic_variance.at<float>(p);
    // Four Monte-Carlo standard errors of the mean (x the factor 2).
    EXPECT_NEAR(u.disparity.at<float>(p), 2.0 * mean, 2.0 * 4.0 * std::sqrt(var / 400000)) << p;
    EXPECT_NEAR(total, 4.0 * var, 0.02 * 4.0 * var) << p;
  }
}

// The AVX-512 loop of the joint bilateral case must give the scalar loop's bits: grey and colour
// guides, widths with and without a tail of < 8 pixels, ratios of the head grid (x2) and of a
// budget scale, and a pixel-level NaN check (the maps are compared as bytes).
TEST(UpsampleMixture, JointBilateralAvx512LoopHasTheScalarLoopsBits) {
  // Where the CPU has AVX-512F the second call of each pair runs mixRow512; without it both run
  // the scalar loop (which the other joint bilateral tests check against their own arithmetic).
  setAvx512Enabled(true);
  EXPECT_EQ(avx512Active(), hasAvx512());
  for (const int ch : {1, 3}) {
    for (const cv::Size full : {cv::Size(64, 20), cv::Size(61, 17), cv::Size(150, 37)}) {
      const cv::Size cs((full.width + 1) / 2, (full.height + 1) / 2);
      const DisparityMaps c = randomMaps(cs, 7 + ch);
      cv::Mat gf(full, CV_8UC(ch)), gc;
      cv::RNG rng(11);
      rng.fill(gf, cv::RNG::UNIFORM, 0, 256);
      gc = coarseGuide(gf, 2)(cv::Rect(0, 0, cs.width, cs.height)).clone();
      JointBilateralOptions o;
      for (const double ratio : {0.5, 0.43}) {
        const cv::Point2d r(ratio, ratio);
        setAvx512Enabled(false);
        const DisparityMaps want =
            upsampleMixture(c, full, 1.7, UpsampleMethod::kJointBilateral, gf, gc, o, r);
        setAvx512Enabled(true);
        const DisparityMaps got =
            upsampleMixture(c, full, 1.7, UpsampleMethod::kJointBilateral, gf, gc, o, r);
        EXPECT_TRUE(test::sameBytes(got.disparity, want.disparity))
            << ch << " " << full << " " << ratio;
        EXPECT_TRUE(test::sameBytes(got.aleatoric_variance, want.aleatoric_variance)) << ch << full;
        EXPECT_TRUE(test::sameBytes(got.epistemic_variance, want.epistemic_variance)) << ch << full;
      }
    }
  }
}

TEST(UpsampleMixture, ConstantMapsKeepTheirVariancesTimesTheFactorSquared) {
  const cv::Size s(8, 6);
  const DisparityMaps c{cv::Mat(s, CV_32FC1, cv::Scalar(10)), cv::Mat(s, CV_32FC1, cv::Scalar(2)),
                        cv::Mat(s, CV_32FC1, cv::Scalar(0.5))};
  cv::Mat gf(12, 16, CV_8UC1, cv::Scalar(100)), gc(s, CV_8UC1, cv::Scalar(100));
  for (UpsampleMethod m : {UpsampleMethod::kBilinear, UpsampleMethod::kJointBilateral}) {
    const DisparityMaps u = upsampleMixture(c, {16, 12}, 2.0, m, gf, gc);
    for (const cv::Point p : {cv::Point(0, 0), cv::Point(7, 5), cv::Point(15, 11)}) {
      EXPECT_NEAR(u.disparity.at<float>(p), 20.0f, 1e-4);
      EXPECT_NEAR(u.aleatoric_variance.at<float>(p), 8.0f, 1e-3);  // no spread: constant d
      EXPECT_NEAR(u.epistemic_variance.at<float>(p), 2.0f, 1e-4);
    }
  }
}

TEST(UpsampleMixture, JointBilateralReproducesATexturedSlantedPlane) {
  // A plane d = 0.7 x + 1.3 y + 5 under a random texture: whatever the range weights, each
  // neighbour extrapolated along its slope predicts the plane, and the mixture spread is 0.
  const cv::Size cs(16, 12), fs(40, 30);
  DisparityMaps c{cv::Mat(cs, CV_32FC1), cv::Mat(cs, CV_32FC1, cv::Scalar(1)),
                  cv::Mat(cs, CV_32FC1, cv::Scalar(0))};
  for (int y = 0; y < cs.height; ++y)
    for (int x = 0; x < cs.width; ++x) c.disparity.at<float>(y, x) = 0.7f * x + 1.3f * y + 5.0f;
  cv::Mat gc(cs, CV_8UC3), gf(fs, CV_8UC3);
  cv::RNG rng(9);
  rng.fill(gc, cv::RNG::UNIFORM, 0, 255);
  rng.fill(gf, cv::RNG::UNIFORM, 0, 255);
  const DisparityMaps j = upsampleMixture(c, fs, 1.0, UpsampleMethod::kJointBilateral, gf, gc);
  const double r = static_cast<double>(cs.width) / fs.width;
  for (const cv::Point p :
       {cv::Point(0, 0), cv::Point(8, 8), cv::Point(20, 14), cv::Point(39, 29)}) {
    const double ux = (p.x + 0.5) * r - 0.5, uy = (p.y + 0.5) * r - 0.5;
    EXPECT_NEAR(j.disparity.at<float>(p), 0.7 * ux + 1.3 * uy + 5.0, 1e-3) << p;
    EXPECT_NEAR(j.aleatoric_variance.at<float>(p), 1.0f, 1e-3) << p;  // no spread on a plane
  }
}

TEST(UpsampleMixture, JointBilateralTakesTheSideOfTheEdgeWhoseColourMatches) {
  // Coarse: left half 10 px in dark, right half 30 px in bright. Full size x2 with the colour
  // edge at full-res column 9 (inside coarse column 4, which averaged both: 20 px, mid grey).
  const cv::Size cs(10, 6), fs(20, 12);
  DisparityMaps c{cv::Mat(cs, CV_32FC1), cv::Mat(cs, CV_32FC1, cv::Scalar(1)),
                  cv::Mat(cs, CV_32FC1, cv::Scalar(0))};
  cv::Mat gc(cs, CV_8UC1), gf(fs, CV_8UC1);
  for (int x = 0; x < cs.width; ++x) {
    c.disparity.col(x) = x < 4 ? 10.0 : (x == 4 ? 20.0 : 30.0);
    gc.col(x) = x < 4 ? 20 : (x == 4 ? 120 : 220);
  }
  for (int x = 0; x < fs.width; ++x) gf.col(x) = x < 9 ? 20 : 220;
  const DisparityMaps j = upsampleMixture(c, fs, 1.0, UpsampleMethod::kJointBilateral, gf, gc);
  const DisparityMaps b = upsampleMixture(c, fs, 1.0, UpsampleMethod::kBilinear);
  // Column 8 is dark: JBU keeps the dark side's 10 px, bilinear blends towards 20.
  EXPECT_NEAR(j.disparity.at<float>(5, 8), 10.0f, 0.5f);
  EXPECT_GT(b.disparity.at<float>(5, 8), 14.0f);
  EXPECT_NEAR(j.disparity.at<float>(5, 10), 30.0f, 0.5f);
  // Where it mixes two sides, the spread shows in the aleatoric variance.
  EXPECT_GT(b.aleatoric_variance.at<float>(5, 8), 10.0f);
  EXPECT_LT(j.aleatoric_variance.at<float>(5, 8), 4.0f);
}

TEST(UpsampleMixture, RejectsBadInputsNamingTheProblem) {
  const DisparityMaps c = randomMaps({8, 6}, 4);
  EXPECT_THROW(upsampleMixture(c, {0, 12}, 2.0, UpsampleMethod::kBilinear), InputError);
  EXPECT_THROW(upsampleMixture(c, {16, 12}, std::nan(""), UpsampleMethod::kBilinear), InputError);
  DisparityMaps bad = c;
  bad.epistemic_variance = cv::Mat(5, 5, CV_32FC1, cv::Scalar(0));
  EXPECT_THROW(upsampleMixture(bad, {16, 12}, 2.0, UpsampleMethod::kBilinear), InputError);
  // Guides missing or of the wrong size for joint_bilateral.
  EXPECT_THROW(upsampleMixture(c, {16, 12}, 2.0, UpsampleMethod::kJointBilateral), InputError);
  cv::Mat gf(12, 16, CV_8UC3), gc(6, 7, CV_8UC3);
  EXPECT_THROW(upsampleMixture(c, {16, 12}, 2.0, UpsampleMethod::kJointBilateral, gf, gc),
               InputError);
  JointBilateralOptions o;
  o.sigma_colour = 0.0;
  EXPECT_THROW(o.validate(), ConfigError);
  EXPECT_THROW(parseUpsampleMethod("bicubic"), ConfigError);
  EXPECT_EQ(parseUpsampleMethod(upsampleMethodName(UpsampleMethod::kJointBilateral)),
            UpsampleMethod::kJointBilateral);
}

TEST(BinomialLowPass, RemovesTheNyquistPatternKeepsAPlaneAndTheMean) {
  cv::Mat m(20, 24, CV_32FC1);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x)
      m.at<float>(y, x) = 2.0f + 0.1f * x + ((x + y) % 2 == 0 ? 0.5f : -0.5f);
  const cv::Mat out = binomialLowPass(m);
  for (int y = 2; y < m.rows - 2; ++y)
    for (int x = 2; x < m.cols - 2; ++x) EXPECT_NEAR(out.at<float>(y, x), 2.0f + 0.1f * x, 1e-5);
  EXPECT_GE(cv::countNonZero(binomialLowPass(cv::Mat(8, 8, CV_32FC1, cv::Scalar(3))) == 3.0f), 64);
  EXPECT_THROW(binomialLowPass(cv::Mat(8, 8, CV_8UC1)), InputError);
}

TEST(PixelBudget, ScalesLargePairsToTheBudgetAndNeverUp) {
  EXPECT_DOUBLE_EQ(budgetScale(320, 240, 1.0, 76800), 1.0);
  EXPECT_DOUBLE_EQ(budgetScale(640, 480, 1.0, 76800), 0.5);
  EXPECT_DOUBLE_EQ(budgetScale(640, 480, 0.25, 76800), 0.25);  // input_scale already fits
  EXPECT_DOUBLE_EQ(budgetScale(640, 480, 0.8, 0), 0.8);        // no budget
  EXPECT_DOUBLE_EQ(budgetScale(100, 100, 1.0, 1000000), 1.0);  // never above 1
  EXPECT_NEAR(budgetScale(1226, 370, 1.0, 76800), std::sqrt(76800.0 / (1226.0 * 370.0)), 1e-12);
  EXPECT_EQ(scaledSize({640, 480}, 0.5), cv::Size(320, 240));
  EXPECT_EQ(scaledSize({427, 370}, 1.0), cv::Size(427, 370));
  EXPECT_EQ(scaledSize({3, 3}, 0.1), cv::Size(1, 1));
}

TEST(PixelBudget, SamplerOptionsBoundTheBudget) {
  SamplerOptions so;
  so.max_input_pixels = 10;
  EXPECT_THROW(so.validate(), ConfigError);
  so.max_input_pixels = 76800;
  EXPECT_NO_THROW(so.validate());
}

}  // namespace
}  // namespace bayes_stereo::core
