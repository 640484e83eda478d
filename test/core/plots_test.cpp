// Plots of the evaluation: size, non-trivial content, argument checks.
#include "bayes_stereo/lab/plots.hpp"

#include <gtest/gtest.h>

#include <opencv2/imgproc.hpp>
#include <random>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

// Pixels that are neither white nor grey-ish: coloured plot content.
int colouredPixels(const cv::Mat& bgr) {
  int n = 0;
  for (int y = 0; y < bgr.rows; ++y)
    for (int x = 0; x < bgr.cols; ++x) {
      const cv::Vec3b p = bgr.at<cv::Vec3b>(y, x);
      const int mx = std::max({p[0], p[1], p[2]}), mn = std::min({p[0], p[1], p[2]});
      n += mx - mn > 60;
    }
  return n;
}

int darkPixels(const cv::Mat& bgr) {
  cv::Mat g;
  cv::cvtColor(bgr, g, cv::COLOR_BGR2GRAY);
  return cv::countNonZero(g < 80);
}

TEST(LinePlot, HasTheRequestedSizeAxesAndCurves) {
  PlotSeries a{"MAE combined", {1.0, 0.5, 0.1}, {2.0, 1.0, 0.3}, plotColor(0), false};
  PlotSeries b{"oracle", {1.0, 0.5, 0.1}, {2.0, 0.4, 0.0}, plotColor(1), true};
  const cv::Mat img = linePlot({a, b}, PlotAxes{"title", "density", "MAE (px)", false, {400, 300}});
  ASSERT_EQ(img.size(), cv::Size(400, 300));
  ASSERT_EQ(img.type(), CV_8UC3);
  EXPECT_GT(colouredPixels(img), 200);  // two curves, legend samples
  EXPECT_GT(darkPixels(img), 1000);     // frame, ticks, text
  // Empty plot: same frame, no curves.
  PlotSeries flat{"flat", {1.0, 2.0}, {0.0, 0.0}, cv::Scalar(0, 0, 0), false};
  EXPECT_LT(colouredPixels(linePlot({flat}, PlotAxes{"t", "x", "y", false, {400, 300}})), 10);
}

TEST(LinePlot, LogAxisAndBadInputs) {
  PlotSeries s{"std", {1, 2, 4, 8, 16}, {1.0, 0.7, 0.5, 0.35, 0.25}, plotColor(2), false};
  const cv::Mat img = linePlot({s}, PlotAxes{"conv", "T", "std (px)", true, {360, 260}});
  EXPECT_EQ(img.size(), cv::Size(360, 260));
  EXPECT_GT(colouredPixels(img), 100);
  EXPECT_THROW(linePlot({}, PlotAxes{}), InputError);
  PlotSeries bad{"bad", {1, 2}, {1}, plotColor(0), false};
  EXPECT_THROW(linePlot({bad}, PlotAxes{}), InputError);
  PlotSeries zero{"zero", {0, 1}, {1, 1}, plotColor(0), false};
  EXPECT_THROW(linePlot({zero}, PlotAxes{"", "", "", true, {300, 200}}), InputError);
}

TEST(ErrorSigmaHistogram, ColoursOnlyOccupiedCells) {
  std::mt19937_64 rng(5);
  std::normal_distribution<float> n(0.0f, 1.0f);
  std::vector<float> e, s;
  for (int i = 0; i < 5000; ++i) {
    const float sig = 0.2f + 2.0f * std::abs(n(rng));
    s.push_back(sig);
    e.push_back(std::abs(sig * n(rng)));
  }
  const cv::Mat img = errorSigmaHistogram(e, s, 5.0, 10.0, "hist", 40, {500, 420});
  ASSERT_EQ(img.size(), cv::Size(500, 420));
  const int full = colouredPixels(img);
  EXPECT_GT(full, 3000);
  // A single pixel fills one cell only: far fewer coloured pixels (the colour bar stays).
  const int one = colouredPixels(errorSigmaHistogram({1.0f}, {1.0f}, 5.0, 10.0, "one", 40));
  EXPECT_LT(one, full / 2);
  EXPECT_THROW(errorSigmaHistogram({1.0f}, {}, 5.0, 10.0, "x"), InputError);
  EXPECT_THROW(errorSigmaHistogram({1.0f}, {1.0f}, 0.0, 10.0, "x"), InputError);
  EXPECT_THROW(errorSigmaHistogram({1.0f}, {1.0f}, 1.0, 1.0, "x", 1), ConfigError);
}

TEST(QualitativePanel, TwoByTwoTilesWithGreyWhereNoGt) {
  const cv::Size sz(120, 80);
  cv::Mat left(sz, CV_8UC3);
  cv::randu(left, 0, 255);
  cv::Mat err(sz, CV_32FC1), sa(sz, CV_32FC1), sc;
  cv::randu(err, 0.0f, 6.0f);
  cv::randu(sa, 0.5f, 2.0f);
  sc = sa * 1.5;
  cv::Mat valid(sz, CV_8UC1, cv::Scalar(255));
  valid(cv::Rect(0, 0, 30, 80)).setTo(0);
  const cv::Mat p = qualitativePanel(left, err, valid, sa, sc, "pair", 900);
  // Tiles keep the image size (fits 900 px): 2 x (120 + 86 bar) + 10 wide.
  EXPECT_EQ(p.cols, 2 * (120 + 86) + 10);
  EXPECT_EQ(p.rows, 2 * (80 + 22) + 30);
  // The no-GT part of the error tile is grey.
  const cv::Vec3b g = p.at<cv::Vec3b>(30 + 22 + 40, (120 + 86 + 10) + 10);
  EXPECT_EQ(g, cv::Vec3b(128, 128, 128));
  EXPECT_GT(colouredPixels(p), 3 * 120 * 80 / 2);
  // Shrinks to the width limit.
  EXPECT_LE(qualitativePanel(left, err, valid, sa, sc, "pair", 300).cols, 300 + 10);
  EXPECT_THROW(qualitativePanel(left, err(cv::Rect(0, 0, 10, 10)).clone(), valid, sa, sc, "x"),
               InputError);
}

}  // namespace
}  // namespace bayes_stereo::core
