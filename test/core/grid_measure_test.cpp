#include "bayes_stereo/lab/grid_measure.hpp"

#include <gtest/gtest.h>

#include <cmath>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

constexpr double kPi = 3.14159265358979323846;

// A smooth disparity-like map: a slanted plane, a few low-frequency waves and white noise
// (std `noise` px), whose spectrum is flat near the 2 and 4 px periods.
cv::Mat smoothMap(int w, int h, double noise, std::uint64_t seed) {
  cv::Mat m(h, w, CV_32FC1);
  cv::RNG rng(seed);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x)
      m.at<float>(y, x) =
          static_cast<float>(20.0 + 0.05 * x - 0.03 * y + 3.0 * std::sin(2 * kPi * x / 90.0) +
                             2.0 * std::cos(2 * kPi * y / 70.0) + rng.gaussian(noise));
  return m;
}

TEST(GridMeasure, SmoothMapWithWhiteNoiseIsNearOne) {
  for (std::uint64_t seed : {1u, 2u, 3u}) {
    const GridRatios r = gridRatios(smoothMap(320, 240, 0.3, seed));
    for (double v : {r.x2, r.x4, r.x8, r.y2, r.y4, r.y8}) {
      EXPECT_GT(v, 0.4) << seed;
      EXPECT_LT(v, 2.5) << seed;
    }
  }
}

TEST(GridMeasure, PlantedFourPixelPatternAlongXIsLarge) {
  cv::Mat m = smoothMap(320, 240, 0.3, 4);
  // A dot grid as a network's stride-2 stages leave it: every 4th column 0.5 px higher.
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; x += 4) m.at<float>(y, x) += 0.5f;
  const GridRatios r = gridRatios(m);
  EXPECT_GT(r.x4, 20.0);
  EXPECT_GT(r.x2, 20.0);  // a one-column spike per period has a 2 px harmonic too
  EXPECT_LT(r.y4, 2.5);
  EXPECT_LT(r.y2, 2.5);
  EXPECT_LT(r.x8, 2.5);  // an 8 px period has no power of its own here
  EXPECT_DOUBLE_EQ(r.worst(), std::max({r.x2, r.x4, r.x8, r.y2, r.y4, r.y8}));
}

TEST(GridMeasure, EightPixelPatternAndPeriodsInNetworkPixels) {
  cv::Mat m = smoothMap(320, 240, 0.3, 7);
  for (int y = 0; y < m.rows; y += 8) m.row(y) += 1.0;  // every 8th row
  const GridRatios r = gridRatios(m);
  EXPECT_GT(r.y8, 20.0);
  EXPECT_LT(r.x8, 2.5);
  // The same map made from a half-size network input: its 8 px period is 4 network px.
  const GridRatios h = gridRatios(m, 0.5);
  EXPECT_GT(h.y4, 20.0);
  EXPECT_LT(h.y8, 2.5);  // 16 px: no power there
  EXPECT_THROW(gridRatios(m, 0.0), InputError);
  EXPECT_THROW(gridRatios(m, 1.5), InputError);
}

TEST(GridMeasure, PlantedTwoPixelPatternAlongYIsLargeAndOnlyThere) {
  cv::Mat m = smoothMap(256, 200, 0.3, 5);
  for (int y = 1; y < m.rows; y += 2) m.row(y) += 0.3;
  const GridRatios r = gridRatios(m);
  EXPECT_GT(r.y2, 20.0);
  EXPECT_LT(r.y4, 2.5);
  EXPECT_LT(r.x2, 2.5);
  EXPECT_LT(r.x4, 2.5);
  EXPECT_LT(r.y8, 2.5);
}

TEST(GridMeasure, SizesNotAMultipleOfFourAndNonFiniteValuesAreHandled) {
  cv::Mat m = smoothMap(322, 243, 0.3, 6);
  m.at<float>(10, 10) = std::numeric_limits<float>::quiet_NaN();
  m.at<float>(20, 20) = std::numeric_limits<float>::infinity();
  const GridRatios r = gridRatios(m);
  for (double v : {r.x2, r.x4, r.x8, r.y2, r.y4, r.y8}) EXPECT_TRUE(std::isfinite(v));
  EXPECT_LT(r.worst(), 3.0);
}

TEST(GridMeasure, RejectsOtherTypesAndSmallMaps) {
  EXPECT_THROW(gridRatios(cv::Mat(64, 64, CV_8UC1, cv::Scalar(1))), InputError);
  EXPECT_THROW(gridRatios(cv::Mat(16, 64, CV_32FC1, cv::Scalar(1))), InputError);
  // A constant map has no grid.
  EXPECT_DOUBLE_EQ(gridRatios(cv::Mat(64, 64, CV_32FC1, cv::Scalar(3))).worst(), 1.0);
}

TEST(GridMeasure, AccumulatorAveragesEachRatio) {
  GridAccumulator acc;
  EXPECT_DOUBLE_EQ(acc.mean().worst(), 1.0);  // nothing measured: no evidence of a grid
  acc.add({1.0, 2.0, 1.0, 3.0, 4.0, 1.0});
  acc.add({3.0, 4.0, 2.0, 5.0, 10.0, 1.0});
  const GridRatios m = acc.mean();
  EXPECT_EQ(acc.count(), 2);
  EXPECT_DOUBLE_EQ(m.x2, 2.0);
  EXPECT_DOUBLE_EQ(m.x4, 3.0);
  EXPECT_DOUBLE_EQ(m.x8, 1.5);
  EXPECT_DOUBLE_EQ(m.y2, 4.0);
  EXPECT_DOUBLE_EQ(m.y4, 7.0);
  EXPECT_DOUBLE_EQ(m.y8, 1.0);
  EXPECT_DOUBLE_EQ(m.worst(), 7.0);
}

}  // namespace
}  // namespace bayes_stereo::core
