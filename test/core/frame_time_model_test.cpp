// The startup estimate's model: a fixed part, a part per network pixel and a part per output
// pixel, fitted from frames at two sizes, by hand; its clamps on noisy timings; its refusals.
#include "bayes_stereo/runtime/frame_time_model.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "bayes_stereo/runtime/checkpoint.hpp"
#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/gcnet.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

TimedFrame frame(cv::Size net, cv::Size out, double total, double up) {
  TimedFrame f;
  f.net = net;
  f.output = out;
  f.total_ms = total;
  f.upsample_ms = up;
  return f;
}

TEST(FrameTimeModel, FitsTheFixedAndPerPixelPartsByHand) {
  // Network parts 100 ms at 320x240 and 32 ms at 160x120: 68 ms per 57,600 px, and
  // 100 - 68 / 57600 * 76800 = 9.33 ms fixed; upsampling 10 ms over 76,800 output px.
  const auto m = fitFrameTimeModel(frame({320, 240}, {320, 240}, 110, 10),
                                   frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  const double slope = 68.0 / 57600.0, fixed = 100.0 - slope * 76800.0;
  EXPECT_NEAR(m.fixed_ms, fixed, 1e-9);
  EXPECT_NEAR(m.ms_per_network_px, slope, 1e-12);
  EXPECT_NEAR(m.ms_per_output_px, 10.0 / 76800.0, 1e-12);
  // Its own frame back, then 640x480 in and out: 9.33 + 362.67 + 40 ms.
  EXPECT_NEAR(m.predict({320, 240}, {320, 240}, 8, 2), 110.0, 1e-9);
  EXPECT_NEAR(m.predict({640, 480}, {640, 480}, 8, 2), fixed + slope * 307200 + 40.0, 1e-9);
  // A network smaller than the camera: the upsampling is the camera's, not the network's.
  EXPECT_NEAR(m.predict({347, 221}, {752, 480}, 8, 2),
              fixed + slope * 347 * 221 + 10.0 / 76800.0 * 752 * 480, 1e-9);
  // MC: the network part scales with the rounds ceil(T / W): T = 16 doubles it, T = 7 does not.
  EXPECT_NEAR(m.predict({320, 240}, {}, 16, 2), 200.0, 1e-9);
  EXPECT_NEAR(m.predict({320, 240}, {}, 7, 2), 100.0, 1e-9);
  // Propagation: one pass whatever T.
  const auto p =
      fitFrameTimeModel(frame({320, 240}, {}, 40, 0), frame({160, 120}, {}, 12, 0), 8, 2, true);
  EXPECT_NEAR(p.predict({320, 240}, {}, 50, 2), 40.0, 1e-9);
  EXPECT_EQ(p.ms_per_output_px, 0.0);
}

TEST(FrameTimeModel, TheBudgetForARateInvertsThePrediction) {
  const auto m = fitFrameTimeModel(frame({320, 240}, {320, 240}, 110, 10),
                                   frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  // The pixels that take 200 ms at a 752x480 camera: predict() of them gives 200 back.
  const double px = m.networkPixelsFor(200.0, {752, 480}, 8, 2);
  const double slope = 68.0 / 57600.0, fixed = 100.0 - slope * 76800.0;
  EXPECT_NEAR(px, (200.0 - 10.0 / 76800.0 * 752 * 480 - fixed) / slope, 1e-6);
  // T = 16: twice the rounds, fewer pixels for the same time.
  EXPECT_LT(m.networkPixelsFor(200.0, {752, 480}, 16, 2), px / 2);
  // A time below the fixed part and the upsampling: no budget holds it.
  EXPECT_EQ(m.networkPixelsFor(5.0, {752, 480}, 8, 2), 0.0);
}

TEST(FrameTimeModel, TheFusionScalesWithInputPixelsAndSgbmLevels) {
  // The warm-up pair at 320x240 in the network and at the input (scale 1): the fusion added
  // 30 ms with SGBM over 96 levels.
  TimedFrame large = frame({320, 240}, {320, 240}, 110, 10);
  large.fusion_ms = 30.0;
  large.fusion_levels = 96;
  const auto m = fitFrameTimeModel(large, frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  EXPECT_NEAR(m.ms_per_fusion_px_level, 30.0 / (76800.0 * 96), 1e-15);
  EXPECT_NEAR(m.fusion_levels_at_scale_1, 96.0, 1e-12);
  // The same pair: 30 ms more than without the fusion.
  const auto off = fitFrameTimeModel(frame({320, 240}, {320, 240}, 110, 10),
                                     frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  EXPECT_NEAR(m.predict({320, 240}, {320, 240}, 8, 2) - off.predict({320, 240}, {320, 240}, 8, 2),
              30.0, 1e-9);
  // A 640x480 camera with the network at 320x240: 4x the pixels, SGBM over 192 levels.
  EXPECT_NEAR(m.fusionMs(76800.0, {640, 480}), 30.0 * 4 * 2, 1e-9);
  // The T samples' rounds do not scale it.
  EXPECT_NEAR(m.predict({320, 240}, {640, 480}, 16, 2) - off.predict({320, 240}, {640, 480}, 16, 2),
              240.0, 1e-9);
  // The budget for a rate still inverts the prediction, fusion included.
  const double px = m.networkPixelsFor(400.0, {640, 480}, 8, 2);
  const double w = std::sqrt(px * 4.0 / 3.0);
  EXPECT_NEAR(
      m.predict(cv::Size(static_cast<int>(w), static_cast<int>(w * 0.75)), {640, 480}, 8, 2), 400.0,
      2.0);
  EXPECT_LT(px, off.networkPixelsFor(400.0, {640, 480}, 8, 2));
  // A difference larger than the fusion's SGBM took on its own thread is noise: the part is
  // that SGBM's wall time. One within it is kept.
  large.fusion_sgbm_ms = 12.0;
  const auto bounded = fitFrameTimeModel(large, frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  EXPECT_NEAR(bounded.ms_per_fusion_px_level, 12.0 / (76800.0 * 96), 1e-15);
  large.fusion_sgbm_ms = 45.0;
  EXPECT_NEAR(fitFrameTimeModel(large, frame({160, 120}, {160, 120}, 35, 3), 8, 2, false)
                  .ms_per_fusion_px_level,
              30.0 / (76800.0 * 96), 1e-15);
}

TEST(FrameTimeModel, AFusionThatReusesTheHintsSgbmIsFreeAtScale1Only) {
  TimedFrame large = frame({320, 240}, {320, 240}, 110, 10);
  large.fusion_ms = 30.0;
  large.fusion_levels = 96;
  large.fusion_reused = true;
  const auto m = fitFrameTimeModel(large, frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  EXPECT_TRUE(m.fusion_free_at_scale_1);
  const auto off = fitFrameTimeModel(frame({320, 240}, {320, 240}, 110, 10),
                                     frame({160, 120}, {160, 120}, 35, 3), 8, 2, false);
  // At the input's own size (a 752x480 camera, no budget) nothing is added ...
  EXPECT_EQ(m.fusionMs(752.0 * 480.0, {752, 480}), 0.0);
  EXPECT_EQ(m.fusionMs(76800.0, {}), 0.0);
  EXPECT_NEAR(m.predict({752, 480}, {752, 480}, 8, 2), off.predict({752, 480}, {752, 480}, 8, 2),
              1e-9);
  // ... while under a budget the fusion's own SGBM runs on the camera's pixels, as before.
  EXPECT_NEAR(m.fusionMs(76800.0, {640, 480}), 30.0 * 4 * 2, 1e-9);
  // A timed part of 0 (noise) still records the reuse.
  large.fusion_ms = 0.0;
  EXPECT_TRUE(fitFrameTimeModel(large, frame({160, 120}, {160, 120}, 35, 3), 8, 2, false)
                  .fusion_free_at_scale_1);
}

TEST(FrameTimeModel, NoisyTimingsNeverGiveANegativePart) {
  // The small frame slower than the large one: all fixed, nothing per pixel.
  auto m =
      fitFrameTimeModel(frame({320, 240}, {}, 50, 0), frame({160, 120}, {}, 60, 0), 8, 2, false);
  EXPECT_NEAR(m.fixed_ms, 50.0, 1e-9);
  EXPECT_EQ(m.ms_per_network_px, 0.0);
  // The small frame nearly free: no fixed part, the large frame's time per pixel.
  m = fitFrameTimeModel(frame({320, 240}, {}, 50, 0), frame({160, 120}, {}, 1, 0), 8, 2, false);
  EXPECT_EQ(m.fixed_ms, 0.0);
  EXPECT_NEAR(m.ms_per_network_px, 50.0 / 76800.0, 1e-12);
}

TEST(FrameTimeModel, RefusesFramesItCannotFit) {
  const auto ok = frame({320, 240}, {}, 50, 0);
  EXPECT_THROW(fitFrameTimeModel(ok, ok, 8, 2, false), ConfigError);  // one size
  EXPECT_THROW(fitFrameTimeModel(frame({160, 120}, {}, 9, 0), ok, 8, 2, false), ConfigError);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(fitFrameTimeModel(ok, frame({160, 120}, {}, nan, 0), 8, 2, false), ConfigError);
  EXPECT_THROW(fitFrameTimeModel(ok, frame({160, 120}, {}, 5, 6), 8, 2, false), ConfigError);
}

TEST(FrameTimeModel, MeasuredOnAnEstimatorKeepsItsSettings) {
  StereoEstimator est(StereoModel::load("random:probabilistic:tiny"), test::tinyOptions(3));
  const auto [left, right] = test::identicalRandomPair({128, 32});
  const FrameTimeModel m = measureFrameTimeModel(est, left, right);
  EXPECT_EQ(m.samples, 3);
  EXPECT_EQ(m.workers, 1);
  EXPECT_FALSE(m.propagation);
  for (const double v : {m.fixed_ms, m.ms_per_network_px, m.ms_per_output_px})
    EXPECT_TRUE(std::isfinite(v) && v >= 0.0) << v;
  EXPECT_GT(m.predict({128, 32}, {}, 3, 1), 0.0);
  // With the fusion on: timed running its own SGBM, then on again as it was. The unguided
  // network computes no hints, so nothing is reused at scale 1.
  est.setSgbmFusion(true);
  const FrameTimeModel fused = measureFrameTimeModel(est, left, right);
  EXPECT_FALSE(fused.fusion_free_at_scale_1);
  EXPECT_TRUE(est.options().sgbm_fusion.enabled);
  EXPECT_TRUE(est.options().sgbm_fusion.reuse_prepared_sgbm);
}

class GuidedFrameTime : public test::TempDirTest {
 protected:
  GuidedFrameTime() : TempDirTest("bayes_stereo_guided_frame_time") {}
};

TEST_F(GuidedFrameTime, AGuidedNetworksFusionAtScale1IsTimedAsReused) {
  test::saveTinyHintedCheckpoint(p("hinted.pt"), 2);
  StereoEstimator est(StereoModel::load(p("hinted.pt")), test::tinyFusedOptions());
  const auto [left, right] = test::identicalRandomPair({128, 32});
  EXPECT_TRUE(est.estimate(left, right).fusion_reused_sgbm);
  const FrameTimeModel m = measureFrameTimeModel(est, left, right);
  EXPECT_TRUE(m.fusion_free_at_scale_1);
  EXPECT_TRUE(est.options().sgbm_fusion.reuse_prepared_sgbm);
  EXPECT_TRUE(est.estimate(left, right).fusion_reused_sgbm);
  // Turned off, the fusion runs its own SGBM at scale 1 too.
  est.setSgbmFusionReuse(false);
  EXPECT_FALSE(est.estimate(left, right).fusion_reused_sgbm);
}

}  // namespace
}  // namespace bayes_stereo::core
