#include "bayes_stereo/runtime/sgbm_fusion.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <opencv2/imgproc.hpp>
#include <random>
#include <string>

#include "bayes_stereo/runtime/error.hpp"

namespace bayes_stereo::core {
namespace {

DisparityMaps uniformMaps(cv::Size s, float d, float aleatoric, float epistemic) {
  return {cv::Mat(s, CV_32FC1, cv::Scalar(d)), cv::Mat(s, CV_32FC1, cv::Scalar(aleatoric)),
          cv::Mat(s, CV_32FC1, cv::Scalar(epistemic))};
}

TEST(SgbmFusion, GatedMeasurementIsAKalmanUpdate) {
  const cv::Size s(4, 3);
  DisparityMaps m = uniformMaps(s, 10.0f, 0.3f, 0.2f);  // v = 0.5 px^2
  cv::Mat measured(s, CV_32FC1, cv::Scalar(0.0f));
  measured.at<float>(1, 2) = 11.0f;  // nu = 1, within 3 sqrt(0.75)
  SgbmFusionOptions o;
  o.enabled = true;
  o.measurement_variance = 0.25;
  const SgbmFusionStats st = fuseCheckedDisparity(m, measured, o);
  EXPECT_EQ(st.fused, 1);
  EXPECT_EQ(st.pixels, 12);
  // By hand: K = 0.5 / 0.75 = 2/3; d = 10 + 2/3; posterior v = 0.5 * 0.25 / 0.75 = 1/6,
  // split 0.3 : 0.2 as before (0.1 and 1/15).
  EXPECT_NEAR(m.disparity.at<float>(1, 2), 10.0 + 2.0 / 3.0, 1e-5);
  EXPECT_NEAR(m.aleatoric_variance.at<float>(1, 2), 0.1, 1e-6);
  EXPECT_NEAR(m.epistemic_variance.at<float>(1, 2), 1.0 / 15.0, 1e-6);
  // Pixels without a measurement keep the network's estimate.
  EXPECT_EQ(m.disparity.at<float>(0, 0), 10.0f);
  EXPECT_EQ(m.aleatoric_variance.at<float>(0, 0), 0.3f);
  EXPECT_EQ(m.epistemic_variance.at<float>(0, 0), 0.2f);
}

TEST(SgbmFusion, OutliersOfTheGateAndTheCapAreRefused) {
  const cv::Size s(3, 1);
  DisparityMaps m = uniformMaps(s, 10.0f, 0.3f, 0.2f);
  cv::Mat measured(s, CV_32FC1, cv::Scalar(0.0f));
  measured.at<float>(0, 0) = 12.7f;  // nu = 2.7 > 3 sqrt(0.75) = 2.60: refused by the gate
  measured.at<float>(0, 1) = 12.5f;  // nu = 2.5: inside the gate and the cap
  SgbmFusionOptions o;
  o.enabled = true;
  o.measurement_variance = 0.25;
  o.gate = 3.0;
  o.max_innovation = 3.0;
  EXPECT_EQ(fuseCheckedDisparity(m, measured, o).fused, 1);
  EXPECT_EQ(m.disparity.at<float>(0, 0), 10.0f);
  EXPECT_NE(m.disparity.at<float>(0, 1), 10.0f);
  // A wide network variance opens the gate; the cap in px still holds.
  DisparityMaps wide = uniformMaps(s, 10.0f, 20.0f, 5.0f);
  measured.at<float>(0, 2) = 14.0f;  // nu = 4 > max_innovation 3
  EXPECT_EQ(fuseCheckedDisparity(wide, measured, o).fused, 2);
  EXPECT_EQ(wide.disparity.at<float>(0, 2), 10.0f);
  o.max_innovation = 5.0;
  DisparityMaps wide2 = uniformMaps(s, 10.0f, 20.0f, 5.0f);
  EXPECT_EQ(fuseCheckedDisparity(wide2, measured, o).fused, 3);
  EXPECT_NEAR(wide2.disparity.at<float>(0, 2), 10.0 + 4.0 * 25.0 / 25.25, 1e-4);
}

TEST(SgbmFusion, UpdateMatchesTheProductOfTheTwoGaussians) {
  // Random pixels: the fused mean and variance are those of N(d, v) N(m, r) normalised.
  const cv::Size s(16, 8);
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> disp(5.0f, 40.0f), var(0.05f, 3.0f), nu(-1.0f, 1.0f);
  DisparityMaps m = uniformMaps(s, 0.0f, 0.0f, 0.0f);
  cv::Mat measured(s, CV_32FC1);
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      m.disparity.at<float>(y, x) = disp(rng);
      m.aleatoric_variance.at<float>(y, x) = var(rng);
      m.epistemic_variance.at<float>(y, x) = var(rng);
      measured.at<float>(y, x) = m.disparity.at<float>(y, x) + nu(rng);
    }
  const DisparityMaps before{m.disparity.clone(), m.aleatoric_variance.clone(),
                             m.epistemic_variance.clone()};
  SgbmFusionOptions o;
  o.enabled = true;
  o.measurement_variance = 0.4;
  o.gate = 10.0;
  EXPECT_EQ(fuseCheckedDisparity(m, measured, o).fused, s.area());
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      const double d = before.disparity.at<float>(y, x), mm = measured.at<float>(y, x);
      const double v =
          before.aleatoric_variance.at<float>(y, x) + before.epistemic_variance.at<float>(y, x);
      const double r = 0.4, post_v = 1.0 / (1.0 / v + 1.0 / r);
      EXPECT_NEAR(m.disparity.at<float>(y, x), post_v * (d / v + mm / r), 1e-4);
      EXPECT_NEAR(m.aleatoric_variance.at<float>(y, x) + m.epistemic_variance.at<float>(y, x),
                  post_v, 1e-5);
    }
}

TEST(SgbmFusion, NonFiniteValuesAreLeftAlone) {
  const cv::Size s(3, 1);
  DisparityMaps m = uniformMaps(s, 10.0f, 0.3f, 0.2f);
  m.disparity.at<float>(0, 0) = std::nanf("");
  m.aleatoric_variance.at<float>(0, 1) = std::numeric_limits<float>::infinity();
  cv::Mat measured(s, CV_32FC1, cv::Scalar(10.5f));
  measured.at<float>(0, 2) = std::nanf("");
  SgbmFusionOptions o;
  o.enabled = true;
  EXPECT_EQ(fuseCheckedDisparity(m, measured, o).fused, 0);
  EXPECT_TRUE(std::isnan(m.disparity.at<float>(0, 0)));
  EXPECT_EQ(m.disparity.at<float>(0, 1), 10.0f);
  EXPECT_EQ(m.disparity.at<float>(0, 2), 10.0f);
}

// A textured fronto-parallel plane at an integer disparity: SGBM's checked pixels carry it, and
// the fused map moves from a biased network estimate onto it.
TEST(SgbmFusion, CheckedSgbmPullsABiasedEstimateOntoThePlane) {
  const cv::Size s(160, 96);
  cv::Mat texture(s.height, s.width + 16, CV_8UC1);
  cv::RNG(7).fill(texture, cv::RNG::UNIFORM, 0, 256);
  cv::GaussianBlur(texture, texture, cv::Size(0, 0), 1.0);
  const int d_true = 12;
  // left(x) = texture(x), right(x) = texture(x + d): x_right = x_left - d.
  const cv::Mat left = texture(cv::Rect(0, 0, s.width, s.height)).clone();
  const cv::Mat right = texture(cv::Rect(d_true, 0, s.width, s.height)).clone();
  const cv::Mat measured = checkedSgbmDisparity(left, right, 32);
  ASSERT_EQ(measured.type(), CV_32FC1);
  int valid = 0, near = 0;
  double sgbm_error = 0.0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x)
      if (measured.at<float>(y, x) > 0.0f) {
        ++valid;
        sgbm_error += std::fabs(measured.at<float>(y, x) - d_true);
        if (std::fabs(measured.at<float>(y, x) - d_true) <= 0.5) ++near;
      }
  EXPECT_GT(valid, s.area() / 2);
  EXPECT_GT(near, valid * 95 / 100);
  EXPECT_LT(sgbm_error / valid, 0.3);
  cv::Mat bgra_l, bgra_r;
  cv::cvtColor(left, bgra_l, cv::COLOR_GRAY2BGRA);
  cv::cvtColor(right, bgra_r, cv::COLOR_GRAY2BGRA);
  EXPECT_GT(cv::countNonZero(checkedSgbmDisparity(bgra_l, bgra_r, 32) > 0.0f), s.area() / 2);

  DisparityMaps m = uniformMaps(s, d_true + 0.8f, 1.0f, 0.5f);
  SgbmFusionOptions o;
  o.enabled = true;
  o.measurement_variance = 0.25;  // K = 1.5 / 1.75
  EXPECT_EQ(fuseCheckedDisparity(m, measured, o).fused, valid);
  double err_before = 0.0, err_after = 0.0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x)
      if (measured.at<float>(y, x) > 0.0f) {
        err_before += 0.8;
        err_after += std::fabs(m.disparity.at<float>(y, x) - d_true);
      }
  EXPECT_LT(err_after, 0.5 * err_before);
}

TEST(SgbmFusion, BadInputsAndOptionsAreRefused) {
  const cv::Size s(8, 4);
  DisparityMaps m = uniformMaps(s, 1.0f, 1.0f, 1.0f);
  SgbmFusionOptions o;
  EXPECT_THROW(fuseCheckedDisparity(m, cv::Mat(), o), InputError);
  EXPECT_THROW(fuseCheckedDisparity(m, cv::Mat(cv::Size(4, 4), CV_32FC1), o), InputError);
  EXPECT_THROW(fuseCheckedDisparity(m, cv::Mat(s, CV_64FC1), o), InputError);
  DisparityMaps odd = uniformMaps(s, 1.0f, 1.0f, 1.0f);
  odd.epistemic_variance = cv::Mat(cv::Size(2, 2), CV_32FC1, cv::Scalar(0.0f));
  EXPECT_THROW(fuseCheckedDisparity(odd, cv::Mat(s, CV_32FC1), o), InputError);
  const cv::Mat grey(s, CV_8UC1, cv::Scalar(1)), deep(s, CV_16UC1, cv::Scalar(1));
  EXPECT_THROW(checkedSgbmDisparity(deep, deep, 32), InputError);
  EXPECT_THROW(checkedSgbmDisparity(grey, cv::Mat(s, CV_8UC3), 32), InputError);
  EXPECT_THROW(checkedSgbmDisparity(grey, grey, 8), ConfigError);
  auto refused = [](auto change, const std::string& text) {
    SgbmFusionOptions bad;
    change(bad);
    try {
      bad.validate();
      ADD_FAILURE() << text << " was accepted";
    } catch (const ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(text), std::string::npos) << e.what();
    }
  };
  refused([](auto& b) { b.measurement_variance = 0.0; }, "measurement_variance");
  refused([](auto& b) { b.measurement_variance = std::nan(""); }, "measurement_variance");
  refused([](auto& b) { b.gate = -1.0; }, "gate");
  refused([](auto& b) { b.gate = 11.0; }, "gate");
  refused([](auto& b) { b.max_innovation = 0.0; }, "max_innovation");
  refused([](auto& b) { b.max_innovation = 65.0; }, "max_innovation");
}

}  // namespace
}  // namespace bayes_stereo::core
