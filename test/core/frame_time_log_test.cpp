// The node's frame-time log: the first input size is timed on its own first frame, which the
// measured mean leaves out; later sizes are logged once and measured from their first frame.
#include "bayes_stereo/runtime/frame_time_log.hpp"

#include <gtest/gtest.h>

#include "bayes_stereo/runtime/error.hpp"
#include "bayes_stereo/runtime/stereo_model.hpp"
#include "test_support.hpp"

namespace bayes_stereo::core {
namespace {

using Start = FrameTimeLog::Start;

TEST(FrameTimeLog, TheFirstSizesTimedFrameIsLeftOutOfTheMeasuredMean) {
  FrameTimeLog log;
  const cv::Size euroc(752, 480);
  EXPECT_EQ(log.begin(euroc), Start::kTimeHere);
  EXPECT_FALSE(log.frameDone(euroc, 1000.0, /*timing_frame=*/true));
  for (const double ms : {10.0, 20.0, 30.0, 40.0}) {
    EXPECT_EQ(log.begin(euroc), Start::kKnown);
    EXPECT_FALSE(log.frameDone(euroc, ms, false));
  }
  const auto m = log.frameDone(euroc, 50.0, false);
  ASSERT_TRUE(m);
  EXPECT_DOUBLE_EQ(m->mean_ms, 30.0);  // (10 + 20 + 30 + 40 + 50) / 5: the 1000 ms is not in it
  EXPECT_TRUE(m->after_timed_frame);
  EXPECT_FALSE(log.frameDone(euroc, 60.0, false));  // once per size
}

TEST(FrameTimeLog, ALaterSizeIsLoggedOnceAndMeasuredFromItsFirstFrame) {
  FrameTimeLog log;
  const cv::Size a(640, 480), b(320, 240);
  EXPECT_EQ(log.begin(a), Start::kTimeHere);
  EXPECT_EQ(log.begin(b), Start::kNewSize);
  std::optional<FrameTimeLog::Measured> m;
  for (int i = 0; i < FrameTimeLog::kFramesMeasured; ++i) m = log.frameDone(b, 8.0 + i, false);
  ASSERT_TRUE(m);
  EXPECT_DOUBLE_EQ(m->mean_ms, 10.0);
  EXPECT_FALSE(m->after_timed_frame);
  // Back to a size seen before: neither logged nor timed again, nor measured.
  EXPECT_EQ(log.begin(a), Start::kKnown);
  for (int i = 0; i < 2 * FrameTimeLog::kFramesMeasured; ++i)
    EXPECT_FALSE(log.frameDone(a, 5.0, false));
  // A frame of another size than the current one (a lane late with an older size) is not counted.
  const cv::Size c(200, 100);
  EXPECT_EQ(log.begin(c), Start::kNewSize);
  for (int i = 0; i < FrameTimeLog::kFramesMeasured; ++i)
    EXPECT_FALSE(log.frameDone(b, 1.0, false));
  for (int i = 0; i + 1 < FrameTimeLog::kFramesMeasured; ++i)
    EXPECT_FALSE(log.frameDone(c, 4.0, false));
  ASSERT_TRUE(log.frameDone(c, 4.0, false));
}

TEST(FrameTimeLog, AStreamOfManySizesLogsTheFirstEightOnly) {
  FrameTimeLog log;
  EXPECT_EQ(log.begin({100, 50}), Start::kTimeHere);
  for (int i = 1; i < FrameTimeLog::kMaxSizes; ++i)
    EXPECT_EQ(log.begin({100 + i, 50}), Start::kNewSize) << i;
  EXPECT_EQ(log.begin({100 + FrameTimeLog::kMaxSizes, 50}), Start::kKnown);
  for (int i = 0; i < FrameTimeLog::kFramesMeasured; ++i)
    EXPECT_FALSE(log.frameDone({100 + FrameTimeLog::kMaxSizes, 50}, 1.0, false));
}

TEST(PrimeInputSize, TimesTheOtherModeAndRestoresTheEstimatorsOwn) {
  StereoEstimator est(StereoModel::load("random:probabilistic:tiny"), test::tinyOptions(3));
  const auto [left, right] = test::identicalRandomPair({128, 32});
  const PrimedTimes own = primeInputSize(est, left, right, false);
  EXPECT_EQ(own.other_ms, 0.0);
  EXPECT_GT(own.own_ms, 0.0);
  const PrimedTimes both = primeInputSize(est, left, right, true);
  EXPECT_GT(both.other_ms, 0.0);
  EXPECT_GT(both.own_ms, 0.0);
  EXPECT_EQ(est.options().uncertainty_mode, UncertaintyMode::kMonteCarlo);
  EXPECT_EQ(est.estimate(left, right).samples, 3);  // still T MC samples, not one pass
  est.setUncertaintyMode(UncertaintyMode::kPropagation);
  EXPECT_GT(primeInputSize(est, left, right, true).other_ms, 0.0);
  EXPECT_EQ(est.options().uncertainty_mode, UncertaintyMode::kPropagation);
  // A pair the estimator refuses: the error comes out, the mode is still the estimator's own.
  est.setUncertaintyMode(UncertaintyMode::kMonteCarlo);
  const cv::Mat narrow = right.colRange(0, 64).clone();
  EXPECT_THROW(primeInputSize(est, left, narrow, true), InputError);
  EXPECT_EQ(est.options().uncertainty_mode, UncertaintyMode::kMonteCarlo);
}

class PrimeGuided : public test::TempDirTest {
 protected:
  PrimeGuided() : TempDirTest("bayes_stereo_prime_guided") {}
};

TEST_F(PrimeGuided, TimesAFrameWithoutTheFusionOnlyWhereItRunsItsOwnSgbm) {
  test::saveTinyHintedCheckpoint(p("hinted.pt"), 3);
  SamplerOptions so = test::tinyFusedOptions();
  const auto [left, right] = test::identicalRandomPair({256, 64});
  // At the input's own size the fusion takes the hints' map: nothing to time without it.
  StereoEstimator native(StereoModel::load(p("hinted.pt")), so);
  EXPECT_EQ(primeInputSize(native, left, right, false).without_fusion_ms, 0.0);
  // Under a budget it runs its own SGBM: timed without it, and on again after.
  so.input_scale = 0.5;
  StereoEstimator budget(StereoModel::load(p("hinted.pt")), so);
  const PrimedTimes t = primeInputSize(budget, left, right, false);
  EXPECT_GT(t.without_fusion_ms, 0.0);
  EXPECT_TRUE(budget.options().sgbm_fusion.enabled);
  const StereoEstimate after = budget.estimate(left, right);
  EXPECT_GT(after.fusion_levels, 0);
  EXPECT_FALSE(after.fusion_reused_sgbm);
}

}  // namespace
}  // namespace bayes_stereo::core
