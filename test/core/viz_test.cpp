// RunningRange and mosaic2x2: the colour ranges and the overview panel of the node's viz topics.
#include "bayes_stereo/runtime/viz.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <vector>

using namespace bayes_stereo::core;

// The epistemic panel was black once: a fixed 2 px range over ~0.05 px values. The running
// percentile range follows the data.
TEST(Viz, RunningRangeFollowsPercentilesAndSmooths) {
  cv::Mat v(1, 101, CV_32FC1);
  for (int i = 0; i <= 100; ++i) v.at<float>(0, i) = 0.001f * i;  // 0 .. 0.1
  EXPECT_NEAR(RunningRange::percentile(v, cv::Mat(), 98.0), 0.098, 1e-6);
  EXPECT_NEAR(RunningRange::percentile(v, cv::Mat(), 0.0), 0.0, 1e-9);
  cv::Mat valid(1, 101, CV_8UC1, cv::Scalar(0));
  valid.at<uint8_t>(0, 50) = 255;
  EXPECT_NEAR(RunningRange::percentile(v, valid, 98.0), 0.05, 1e-6);
  EXPECT_TRUE(std::isnan(RunningRange::percentile(v, cv::Mat(1, 101, CV_8UC1, cv::Scalar(0)), 50)));

  RunningRange r(0.0, 98.0, 0.5);
  EXPECT_FALSE(r.initialised());
  r.update(v, cv::Mat());
  EXPECT_NEAR(r.lo(), 0.0, 1e-9);
  EXPECT_NEAR(r.hi(), 0.098, 1e-6);
  cv::Mat w = v * 3.0;  // next frame three times larger: halfway there with smoothing 0.5
  r.update(w, cv::Mat());
  EXPECT_NEAR(r.hi(), 0.5 * 0.098 + 0.5 * 0.294, 1e-6);
  r.update(cv::Mat(1, 4, CV_32FC1, cv::Scalar(NAN)), cv::Mat());  // nothing valid: unchanged
  EXPECT_NEAR(r.hi(), 0.5 * 0.098 + 0.5 * 0.294, 1e-6);
  RunningRange c(2.0, 98.0);
  c.update(cv::Mat(2, 2, CV_32FC1, cv::Scalar(5.0f)), cv::Mat());
  EXPECT_GT(c.hi(), c.lo()) << "a constant image still gives a usable range";
  EXPECT_THROW(RunningRange(50.0, 10.0), std::invalid_argument);
}

TEST(Viz, Mosaic2x2PlacesTilesRowByRow) {
  std::vector<cv::Mat> tiles;
  for (int i = 0; i < 4; ++i)
    tiles.emplace_back(40, 80, CV_8UC3, cv::Scalar(10 + 60 * i, 200 - 40 * i, 50));
  const cv::Mat m = mosaic2x2(tiles, {"a", "", "", "d"}, 40);  // tiles halved to 40x20
  ASSERT_EQ(m.size(), cv::Size(80, 40));
  EXPECT_EQ(m.at<cv::Vec3b>(15, 20), cv::Vec3b(10, 200, 50));   // top left, below the caption
  EXPECT_EQ(m.at<cv::Vec3b>(5, 60), cv::Vec3b(70, 160, 50));    // top right, no caption
  EXPECT_EQ(m.at<cv::Vec3b>(35, 20), cv::Vec3b(130, 120, 50));  // bottom left
  EXPECT_EQ(m.at<cv::Vec3b>(35, 60), cv::Vec3b(190, 80, 50));   // bottom right
  EXPECT_NE(m.at<cv::Vec3b>(1, 1), cv::Vec3b(10, 200, 50)) << "caption band darkened";
}
