// The controlled domain shifts keep the ground truth; the flipped pair is a valid pair.
#include "bayes_stereo/lab/domain_shift.hpp"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>

#include "bayes_stereo/lab/synthetic_generator.hpp"
#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

DatasetSample syntheticPair(std::uint64_t seed) {
  SyntheticOptions o;
  o.width = 160;
  o.height = 96;
  o.max_disparity = 24.0f;
  o.natural_textures = false;
  o.photometric_augmentation = false;
  o.textureless_probability = 0.0f;
  const StereoSample s = SyntheticGenerator(o).generate(seed);
  DatasetSample d;
  d.name = "synthetic";
  d.left = s.left;
  d.right = s.right;
  d.disparity = s.disparity;
  d.valid = cv::Mat(s.disparity.size(), CV_8UC1, cv::Scalar(255));
  d.nonoccluded = 255 - s.occlusion;
  return d;
}

// Mean |L(x) - R(x - d)| (grey, bilinear in R) over pixels where `mask` is set, and their count.
double photometricError(const DatasetSample& s, const cv::Mat& mask, int* count = nullptr) {
  cv::Mat lg, rg;
  cv::cvtColor(s.left, lg, cv::COLOR_BGR2GRAY);
  cv::cvtColor(s.right, rg, cv::COLOR_BGR2GRAY);
  double sum = 0;
  int n = 0;
  for (int y = 0; y < lg.rows; ++y)
    for (int x = 0; x < lg.cols; ++x) {
      if (!mask.at<uchar>(y, x)) continue;
      const double xr = x - s.disparity.at<float>(y, x);
      const int x0 = static_cast<int>(std::floor(xr));
      if (x0 < 0 || x0 + 1 >= rg.cols) continue;
      const double t = xr - x0;
      const double r = (1 - t) * rg.at<uchar>(y, x0) + t * rg.at<uchar>(y, x0 + 1);
      sum += std::abs(lg.at<uchar>(y, x) - r);
      ++n;
    }
  if (count) *count = n;
  return n ? sum / n : 1e9;
}

TEST(DomainShift, FlippedPairHasTheSameGeometry) {
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const DatasetSample s = syntheticPair(seed);
    const DatasetSample f = applyShift(s, DomainShift::kFlip, {});
    ASSERT_EQ(f.left.size(), s.left.size());
    // The new views are the old ones swapped and mirrored.
    cv::Mat m;
    cv::flip(s.right, m, 1);
    EXPECT_EQ(cv::norm(f.left, m, cv::NORM_INF), 0.0);
    cv::flip(s.left, m, 1);
    EXPECT_EQ(cv::norm(f.right, m, cv::NORM_INF), 0.0);
    ASSERT_FALSE(f.nonoccluded.empty());
    // The new GT explains the new pair as well as the old GT explains the old pair: the new left
    // pixel x matches the new right pixel x - d (positive d), on most of the image.
    int n_old = 0, n_new = 0;
    const double e_old = photometricError(s, s.nonoccluded, &n_old);
    const double e_new = photometricError(f, f.nonoccluded, &n_new);
    EXPECT_GT(n_new, 0.7 * n_old) << seed;
    EXPECT_LT(e_new, e_old + 1.5) << seed;
    // ... and a wrong GT would not: the new pair read with the old (unwarped, unmirrored) map.
    DatasetSample wrong = f;
    wrong.disparity = s.disparity;
    EXPECT_GT(photometricError(wrong, f.nonoccluded), 3.0 * e_new + 0.5)
        << seed << ": old " << e_old << " new " << e_new;
    // Disparities are the same set of surfaces: the same range, all positive.
    double lo0, hi0, lo1, hi1;
    cv::minMaxLoc(s.disparity, &lo0, &hi0, nullptr, nullptr, s.valid);
    cv::minMaxLoc(f.disparity, &lo1, &hi1, nullptr, nullptr, f.valid);
    EXPECT_GE(lo1, lo0 - 1e-3);
    EXPECT_LE(hi1, hi0 + 1e-3);
    // Flipping twice gives the original pair and, where both views see the surface, its GT.
    const DatasetSample ff = applyShift(f, DomainShift::kFlip, {});
    EXPECT_EQ(cv::norm(ff.left, s.left, cv::NORM_INF), 0.0);
    EXPECT_EQ(cv::norm(ff.right, s.right, cv::NORM_INF), 0.0);
    cv::Mat both = ff.nonoccluded & s.nonoccluded;
    const int nb = cv::countNonZero(both);
    EXPECT_GT(nb, 0.8 * cv::countNonZero(s.nonoccluded)) << seed;
    cv::Mat diff;
    cv::absdiff(ff.disparity, s.disparity, diff);
    EXPECT_LT(cv::countNonZero((diff > 0.05f) & both), 0.02 * nb) << seed;
  }
}

TEST(DomainShift, ConstantDisparityWarpIsExact) {
  // Fronto-parallel d = 5.25: right pixel x_r has d 5.25 wherever a left pixel lands.
  cv::Mat d(3, 40, CV_32FC1, cv::Scalar(5.25f)), valid(3, 40, CV_8UC1, cv::Scalar(255)), rv, rs;
  const cv::Mat r = warpDisparityToRight(d, valid, cv::Mat(), rv, rs);
  EXPECT_TRUE(rs.empty());
  for (int x = 0; x < 40; ++x) {
    // Left pixels 0..39 land at -5.25..33.75: right pixels 0..33 are covered.
    EXPECT_EQ(rv.at<uchar>(1, x) != 0, x <= 33) << x;
    if (x <= 33) {
      EXPECT_NEAR(r.at<float>(1, x), 5.25f, 1e-6) << x;
    }
  }
  // The nearer surface wins: d = 10 on left x in [20, 30), 2 elsewhere.
  d.setTo(2.0f);
  d.colRange(20, 30).setTo(10.0f);
  const cv::Mat r2 = warpDisparityToRight(d, valid, cv::Mat(), rv, rs);
  for (int xr = 10; xr <= 19; ++xr) EXPECT_FLOAT_EQ(r2.at<float>(0, xr), 10.0f) << xr;
  // Right x_r in [20, 27] would see left pixels 22..29 on the far surface: hidden there, no GT.
  for (int xr = 20; xr <= 27; ++xr) EXPECT_EQ(rv.at<uchar>(0, xr), 0) << xr;
  EXPECT_FLOAT_EQ(r2.at<float>(0, 30), 2.0f);
}

TEST(DomainShift, PhotometricShiftsKeepTheGroundTruth) {
  const DatasetSample s = syntheticPair(7);
  for (DomainShift sh : allShifts()) {
    if (sh == DomainShift::kFlip) continue;
    const DatasetSample o = applyShift(s, sh, {}, 3);
    EXPECT_EQ(cv::norm(o.disparity, s.disparity, cv::NORM_INF), 0.0) << shiftName(sh);
    EXPECT_EQ(cv::norm(o.valid, s.valid, cv::NORM_INF), 0.0);
    EXPECT_EQ(o.left.type(), s.left.type());
    EXPECT_GT(cv::norm(o.left, s.left, cv::NORM_L1), 0.0) << shiftName(sh);
  }
  const DatasetSample inv = applyShift(s, DomainShift::kInvert, {});
  EXPECT_EQ(inv.left.at<cv::Vec3b>(5, 5)[1], 255 - s.left.at<cv::Vec3b>(5, 5)[1]);
  // Grey: three equal channels, the luma of the colour pixel (0.299 R + 0.587 G + 0.114 B).
  const DatasetSample grey = applyShift(s, DomainShift::kGrey, {});
  ASSERT_EQ(grey.left.type(), CV_8UC3);
  int coloured = 0;
  for (int y = 0; y < s.left.rows; ++y)
    for (int x = 0; x < s.left.cols; ++x) {
      const cv::Vec3b c = s.left.at<cv::Vec3b>(y, x), g = grey.left.at<cv::Vec3b>(y, x);
      EXPECT_TRUE(g[0] == g[1] && g[1] == g[2]) << x << "," << y;
      EXPECT_NEAR(g[0], 0.299 * c[2] + 0.587 * c[1] + 0.114 * c[0], 1.0) << x << "," << y;
      coloured += c[0] != c[1] || c[1] != c[2];
    }
  EXPECT_GT(coloured, s.left.total() / 2) << "the test pair must be in colour";
  // Noise: std ~ noise_sigma (clipping aside), reproducible by index, different across indices.
  DomainShiftOptions no;
  no.noise_sigma = 10.0;
  const DatasetSample n1 = applyShift(s, DomainShift::kNoise, no, 1);
  EXPECT_EQ(cv::norm(n1.left, applyShift(s, DomainShift::kNoise, no, 1).left, cv::NORM_INF), 0.0);
  EXPECT_GT(cv::norm(n1.left, applyShift(s, DomainShift::kNoise, no, 2).left, cv::NORM_INF), 0.0);
  cv::Mat a, b;
  n1.left.convertTo(a, CV_32F);
  s.left.convertTo(b, CV_32F);
  cv::Scalar mean, sd;
  const cv::Mat diff = a - b;
  cv::meanStdDev(diff.reshape(1), mean, sd);
  EXPECT_NEAR(sd[0], 10.0, 1.5);
  EXPECT_EQ(applyShift(s, DomainShift::kNone, {}).name, s.name);
}

TEST(DomainShift, NamesAndBadOptions) {
  for (DomainShift sh : allShifts()) EXPECT_EQ(parseShift(shiftName(sh)), sh);
  EXPECT_EQ(parseShift("none"), DomainShift::kNone);
  EXPECT_THROW(parseShift("fog"), ConfigError);
  DomainShiftOptions o;
  o.blur_sigma = 0.0;
  EXPECT_THROW(o.validate(), ConfigError);
  o = {};
  o.noise_sigma = -1.0;
  EXPECT_THROW(applyShift(syntheticPair(1), DomainShift::kNoise, o), ConfigError);
}

}  // namespace
}  // namespace bayes_stereo::core
